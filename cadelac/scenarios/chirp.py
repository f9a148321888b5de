"""``chirp``: excitation references (paper eq. 8) on random unseen payloads (the paper's
simulation study)."""

from __future__ import annotations

import numpy as np

from cadelac.robot.payload import Payload
from cadelac.robot.spec import RobotSpec
from cadelac.scenarios.episode import EpisodeSpec, ScenarioConfig
from cadelac.scenarios.registry import register_scenario
from cadelac.trajectories.excitation import ExcitationConfig, sample_excitation


@register_scenario("chirp")
def chirp(spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    """Excitation references (paper eq. 8) on random unseen payloads (the simulation study)."""
    out = []
    exc = ExcitationConfig()
    duration = config.duration or exc.period
    for env in range(1, config.envs + 1):
        # A stream tagged "eval" so that equal integers never reproduce the training draws.
        env_rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(7, env)))
        mass = float(env_rng.uniform(*config.mass_range))
        com = env_rng.uniform(config.com_range[0], config.com_range[1], 3)
        payload = Payload(mass, (float(com[0]), float(com[1]), float(com[2])))
        for traj in range(config.trajs):
            ss = np.random.SeedSequence(config.seed, spawn_key=(7, env, traj + 1))
            seed = int(ss.generate_state(1)[0])
            ref = sample_excitation(spec, np.random.default_rng(seed), exc)
            out.append(EpisodeSpec(env, traj, seed, ref, duration, payload))
    return out
