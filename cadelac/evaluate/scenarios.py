"""Evaluation scenarios: what reference to track and which payload is attached when.

A scenario expands into :class:`EpisodeSpec` values (a reference, a duration and a payload
schedule). Scenarios are pluggable: :func:`register_scenario` adds one by name and
:func:`make_episodes` builds the episodes of a named scenario.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from cadelac.errors import ConfigError
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec
from cadelac.trajectories.excitation import ExcitationConfig, sample_excitation


class Reference(Protocol):
    """A joint reference: ``evaluate(t (T,)) -> (q_ref, qd_ref, qdd_ref)``, each (T, nq)."""

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class PayloadEvent:
    """At ``time`` [s] the payload becomes ``payload`` (pick: a mass, drop: none)."""

    time: float
    payload: Payload


@dataclass(frozen=True)
class EpisodeSpec:
    """One evaluation episode."""

    env_id: int
    traj_id: int
    seed: int
    reference: Reference
    duration: float  # [s]
    payload: Payload = NO_PAYLOAD  # attached at t = 0
    events: tuple[PayloadEvent, ...] = field(default=())
    info: dict[str, Any] = field(default_factory=dict)

    def payload_at(self, t: float) -> Payload:
        current = self.payload
        for ev in self.events:
            if ev.time <= t + 1e-12:
                current = ev.payload
        return current


@dataclass(frozen=True)
class ScenarioConfig:
    """Knobs shared by the scenarios (each uses the ones that apply to it)."""

    envs: int = 30
    trajs: int = 20
    seed: int = 1
    duration: float | None = None  # [s]; None: the scenario's own
    mass_range: tuple[float, float] = (0.0, 4.0)
    com_range: tuple[float, float] = (-0.3, 0.3)
    masses: tuple[float, ...] = (0.3, 1.3, 2.3)  # lemniscate payloads [kg]

    def __post_init__(self) -> None:
        if self.envs < 1 or self.trajs < 1:
            raise ConfigError("envs and trajs must be >= 1")
        if self.duration is not None and not self.duration > 0:
            raise ConfigError("duration must be > 0 s")
        if self.mass_range[0] < 0 or self.mass_range[0] > self.mass_range[1]:
            raise ConfigError(f"invalid mass_range {self.mass_range}")
        if self.com_range[0] > self.com_range[1]:
            raise ConfigError(f"invalid com_range {self.com_range}")


ScenarioFactory = Callable[[RobotSpec, ScenarioConfig], list[EpisodeSpec]]
_SCENARIOS: dict[str, ScenarioFactory] = {}


def register_scenario(name: str) -> Callable[[ScenarioFactory], ScenarioFactory]:
    def deco(fn: ScenarioFactory) -> ScenarioFactory:
        _SCENARIOS[name] = fn
        return fn

    return deco


def available_scenarios() -> list[str]:
    return sorted(_SCENARIOS)


def make_episodes(name: str, spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    try:
        factory = _SCENARIOS[name]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {name!r}; available: {', '.join(available_scenarios())}"
        ) from None
    return factory(spec, config)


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
