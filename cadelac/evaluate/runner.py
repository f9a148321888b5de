"""``eval``: closed-loop evaluation of one controller on one scenario, parallel over episodes.

Writes into the output directory:

* ``eval_results.json`` — config, per-episode metrics, aggregates, timing (keys in
  ``docs/eval_results.md``);
* ``metrics.csv`` — one row per episode and joint;
* ``episodes.h5`` — every episode log in the project's dataset format (``kind = eval-log``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadelac import __version__
from cadelac.errors import ConfigError, RunDirError
from cadelac.evaluate.metrics import aggregate, episode_metrics, timing_stats
from cadelac.evaluate.policy import PolicyContext, available_policies, make_policy
from cadelac.evaluate.rollout import RolloutResult, RolloutSettings, rollout
from cadelac.evaluate.scenarios import ScenarioConfig, available_scenarios, make_episodes
from cadelac.io.dataset import DatasetAttrs, write_log
from cadelac.robot import NominalModel, get_robot
from cadelac.sim.world import ArmSim, SimConfig

RESULTS_FILE = "eval_results.json"


@dataclass(frozen=True)
class EvalConfig:
    controller: str
    scenario: str = "chirp"
    robot: str = "panda"
    run_dir: str | None = None
    mode: str = "direct"
    scenario_config: ScenarioConfig = field(default_factory=ScenarioConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    horizon: int = 12
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.controller not in available_policies():
            raise ConfigError(
                f"unknown controller {self.controller!r}; available: "
                f"{', '.join(available_policies())}"
            )
        if self.scenario not in available_scenarios():
            raise ConfigError(
                f"unknown scenario {self.scenario!r}; available: {', '.join(available_scenarios())}"
            )
        if self.mode not in ("direct", "robot"):
            raise ConfigError(f"mode must be 'direct' or 'robot', got {self.mode!r}")
        if self.horizon < 1:
            raise ConfigError("horizon must be >= 1")
        # Fail before any directory or episode is made (the policy would, much later).
        if self.controller == "cadelac" and not self.run_dir:
            raise ConfigError("the cadelac controller needs --run DIR (a trained run)")
        if self.run_dir and not Path(self.run_dir).exists():
            raise RunDirError(f"no run directory or checkpoint at {self.run_dir}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _run_chunk(config: EvalConfig, indices: list[int]) -> list[RolloutResult]:
    spec = get_robot(config.robot)
    nominal = NominalModel(spec)
    episodes = make_episodes(config.scenario, spec, config.scenario_config)
    context = PolicyContext(
        nominal=nominal,
        dt=config.sim.control_dt,
        horizon=config.horizon,
        run_dir=Path(config.run_dir) if config.run_dir else None,
        options=config.options,
    )
    policy = make_policy(config.controller, context)
    # A scenario with a swinging payload needs the pendulum's hinges in the world.
    needs_pendulum = any(episodes[i].pendulum is not None for i in indices)
    sim_cfg = dataclasses.replace(config.sim, pendulum=True) if needs_pendulum else config.sim
    sim = ArmSim(spec, sim_cfg, nominal=nominal)
    settings = RolloutSettings(mode=config.mode, horizon=config.horizon)  # type: ignore[arg-type]
    out = []
    for i in indices:
        ep = episodes[i]
        sim.rng = np.random.default_rng(ep.seed)
        out.append(rollout(sim, nominal, policy, ep, settings))
    return out


@dataclass
class EvalOutput:
    out_dir: Path
    results: dict[str, Any]


def evaluate(
    config: EvalConfig,
    out_dir: Path,
    *,
    workers: int = 1,
    force: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> EvalOutput:
    """Run every episode of the scenario with the controller; write results into ``out_dir``."""
    if workers < 1:
        raise ConfigError("workers must be >= 1")
    out_dir = Path(out_dir)
    if (out_dir / RESULTS_FILE).exists() and not force:
        raise RunDirError(f"{out_dir} already holds {RESULTS_FILE}; pass --force or another --out")
    spec = get_robot(config.robot)
    n = len(make_episodes(config.scenario, spec, config.scenario_config))
    out_dir.mkdir(parents=True, exist_ok=True)
    n_procs = min(workers, n)
    start = time.perf_counter()
    results: list[RolloutResult] = []
    if n_procs <= 1:
        for i in range(n):
            results.extend(_run_chunk(config, [i]))
            if on_progress:
                on_progress(len(results), n)
    else:
        # Smaller chunks give progress; each worker keeps its compiled controller per chunk.
        small = [list(range(i, min(i + 2, n))) for i in range(0, n, 2)]
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=n_procs, mp_context=ctx) as pool:
            for part in pool.map(_run_chunk, [config] * len(small), small):
                results.extend(part)
                if on_progress:
                    on_progress(len(results), n)
    wall = time.perf_counter() - start

    deadline = config.sim.control_dt * 1e3
    per_episode = [episode_metrics(r.record, r.diverged) for r in results]
    total = np.concatenate([r.total_ms for r in results]) if results else np.zeros(0)
    model = np.concatenate([r.model_ms for r in results]) if results else np.zeros(0)
    statuses: dict[str, int] = {}
    for r in results:
        for k, v in r.statuses.items():
            statuses[k] = statuses.get(k, 0) + v
    summary = {
        "format": "cadelac-eval-results",
        "version": 1,
        "cadelac_version": __version__,
        "controller": config.controller,
        "scenario": config.scenario,
        "mode": config.mode,
        "robot": config.robot,
        "run_dir": config.run_dir,
        "config": config.to_dict(),
        "joint_names": list(spec.joint_names),
        "aggregate": aggregate(per_episode),
        "timing_ms": {
            "total": timing_stats(total, deadline),
            "model": timing_stats(model, deadline),
            "deadline_ms": deadline,
        },
        "solver_status": statuses,
        "wall_seconds": wall,
        "episodes": per_episode,
    }
    tmp = out_dir / (RESULTS_FILE + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    os.replace(tmp, out_dir / RESULTS_FILE)
    _write_csv(out_dir / "metrics.csv", per_episode, spec.joint_names)
    attrs = DatasetAttrs(
        robot=config.robot,
        dt=config.sim.control_dt,
        joint_names=spec.joint_names,
        config=json.loads(json.dumps(config.to_dict())),
        seed=config.scenario_config.seed,
        kind="eval-log",
    )
    write_log(out_dir / "episodes.h5", attrs, [r.record for r in results], force=True)
    return EvalOutput(out_dir, summary)


def _write_csv(path: Path, episodes: list[dict[str, Any]], joints: tuple[str, ...]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "episode",
                "env_id",
                "traj_id",
                "payload_mass",
                "diverged",
                "joint",
                "position_rmse",
                "velocity_rmse",
                "residual_rmse",
                "ee_rmse",
            ]
        )
        for e in episodes:
            for j, name in enumerate(joints):
                w.writerow(
                    [
                        e["name"],
                        e["env_id"],
                        e["traj_id"],
                        e["payload_mass"],
                        e["diverged"],
                        name,
                        e["position_rmse"][j],
                        e["velocity_rmse"][j],
                        e["residual_rmse"][j],
                        e["ee_rmse"],
                    ]
                )
