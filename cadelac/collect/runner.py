"""``collect``: LQR data collection over payload environments, in parallel, into one dataset.

Work is split by environment (one payload, ``trajs`` trajectories). Every environment draws
from its own seed stream ``SeedSequence(seed, spawn_key=(env_id,))``, so the data does not
depend on the number of workers or on the order in which environments finish, and an
interrupted run resumed with ``--resume`` produces the same file as an uninterrupted one.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cadelac.collect.config import CollectConfig
from cadelac.collect.episode import run_episode
from cadelac.control.lqr import ComputedTorqueLQR
from cadelac.errors import ConfigError, DatasetError
from cadelac.executors import Executor, make_executor
from cadelac.executors.local import available_cores
from cadelac.io import DatasetAttrs, DatasetBuilder, EpisodeRecord, split_envs
from cadelac.procs import WorkerDiedError, deferred_interrupts, terminate_as_interrupt
from cadelac.robot import NominalModel, Payload, get_robot
from cadelac.robot.payload import NO_PAYLOAD
from cadelac.sim.world import ArmSim
from cadelac.trajectories.excitation import sample_excitation


class EnvResult(NamedTuple):
    env_id: int
    episodes: list[EpisodeRecord]
    diverged: int
    saturated_fraction: float
    seconds: float


@dataclass
class CollectSummary:
    """What a collection produced (for the CLI table and the benchmark)."""

    path: Path
    envs: int = 0
    skipped_envs: int = 0  # already done in an interrupted run (resume)
    empty_envs: int = 0  # every episode diverged: not in the file
    episodes: int = 0
    samples: int = 0
    diverged: int = 0
    saturated_fraction: float = 0.0
    seconds: float = 0.0
    train_envs: list[int] = field(default_factory=list)
    val_envs: list[int] = field(default_factory=list)

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else float("nan")


def env_payload(config: CollectConfig, env_id: int) -> Payload:
    """Payload of environment ``env_id``: none for env 0, else uniform in the configured box."""
    if env_id == 0:
        return NO_PAYLOAD
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(env_id,)))
    mass = rng.uniform(*config.mass_range)
    com = rng.uniform(config.com_range[0], config.com_range[1], 3)
    return Payload(float(mass), (float(com[0]), float(com[1]), float(com[2])))


def episode_seed(config: CollectConfig, env_id: int, traj_id: int) -> int:
    """The 32-bit seed of one trajectory's draws, stored in the episode's ``seed`` attribute."""
    ss = np.random.SeedSequence(config.seed, spawn_key=(env_id, traj_id + 1))
    return int(ss.generate_state(1)[0])


def collect_env(config: CollectConfig, env_id: int) -> EnvResult:
    """Run every trajectory of one environment (the unit of parallel work: an executor's
    task, ``config`` its shared input)."""
    start = time.perf_counter()
    spec = get_robot(config.robot)
    nominal = NominalModel.for_world(spec, config.sim.world)
    controller = ComputedTorqueLQR(nominal, config.sim.control_dt, config.lqr)
    payload = env_payload(config, env_id)
    # An all-zero dither is none: the paper's data, to the bit (no draw, no re-clamp).
    dither = np.asarray(config.torque_dither, dtype=float) if any(config.torque_dither) else None
    episodes: list[EpisodeRecord] = []
    diverged = 0
    saturated = 0.0
    for traj_id in range(config.trajs):
        seed = episode_seed(config, env_id, traj_id)
        rng = np.random.default_rng(seed)
        traj = sample_excitation(spec, rng, config.excitation)
        # One simulator per environment; its noise stream is re-seeded per trajectory.
        if traj_id == 0:
            sim = ArmSim(spec, config.sim, nominal=nominal)
        sim.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
        out = run_episode(
            sim,
            nominal,
            controller,
            traj,
            payload,
            config.samples_per_episode,
            env_id=env_id,
            traj_id=traj_id,
            seed=seed,
            dither=dither,
        )
        saturated += out.saturated_fraction
        if out.diverged:
            diverged += 1  # never enters the dataset; counted in the summary
        else:
            episodes.append(out.record)
    return EnvResult(
        env_id, episodes, diverged, saturated / config.trajs, time.perf_counter() - start
    )


def dataset_attrs(config: CollectConfig) -> DatasetAttrs:
    spec = get_robot(config.robot)
    return DatasetAttrs(
        robot=config.robot,
        dt=config.sim.control_dt,
        joint_names=spec.joint_names,
        config=config.to_dict(),
        seed=config.seed,
        kind="dataset",
    )


def default_workers() -> int:
    return available_cores()


def collect(
    config: CollectConfig,
    out: Path,
    *,
    workers: int | None = None,
    executor: Executor | None = None,
    force: bool = False,
    resume: bool = False,
    on_env_done: Callable[[EnvResult], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> CollectSummary:
    """Collect ``config`` into ``out`` (HDF5), parallel over environments.

    Args:
        workers: processes (default: all cores); 1 runs in this process. Used when no
            ``executor`` is given (then a process pool).
        executor: where the environments run (one task each); the results are bit for
            bit the same on every executor.
        force: overwrite an existing ``out`` / discard an interrupted collection.
        resume: keep the environments finished by an interrupted collection of the same config.
        on_start: called with (environments to run, samples to collect) before work starts.
        on_env_done: called in this process after each environment is safely on disk.

    An interrupted collection (Ctrl-C, SIGTERM, or the parent killed) keeps every environment
    already written; its worker processes end with it (:mod:`cadelac.procs`).

    Raises:
        KeyboardInterrupt: on Ctrl-C or SIGTERM, after the workers were stopped.
        WorkerDiedError: a worker died more often than the executor retries.
    """
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if executor is None:
        executor = make_executor("process", workers=workers)
    out = Path(out)
    if not out.parent.exists():
        raise ConfigError(f"output directory {out.parent} does not exist")
    if not out.parent.is_dir():
        raise ConfigError(f"output directory {out.parent} is not a directory")
    if not os.access(out.parent, os.W_OK):
        raise ConfigError(f"output directory {out.parent} is not writable")

    builder = DatasetBuilder(out, dataset_attrs(config), force=force, resume=resume)
    done = builder.completed_envs() if resume else set()
    todo = [e for e in config.env_ids if e not in done]
    summary = CollectSummary(path=out, skipped_envs=len(done))
    if on_start is not None:
        on_start(len(todo), len(todo) * config.trajs * config.samples_per_episode)
    start = time.perf_counter()
    sat_sum = 0.0

    def finish(result: EnvResult) -> None:
        nonlocal sat_sum
        # An environment whose every episode diverged has nothing to store; it is counted
        # (diverged, empty_envs) and left out of the file and its split.
        # A Ctrl-C now is acted on once this shard is whole and reported.
        with deferred_interrupts():
            if result.episodes:
                builder.write_env(result.env_id, result.episodes)
            else:
                summary.empty_envs += 1
            summary.envs += 1
            summary.episodes += len(result.episodes)
            summary.samples += sum(ep.num_samples for ep in result.episodes)
            summary.diverged += result.diverged
            sat_sum += result.saturated_fraction
            if on_env_done is not None:
                on_env_done(result)

    # SIGTERM stops like Ctrl-C: finished environments are on disk, the workers are killed.
    with terminate_as_interrupt():
        try:
            with executor:
                executor.map(
                    collect_env,
                    [(e,) for e in todo],
                    lambda i, result: finish(result),
                    shared=config,
                )
        except WorkerDiedError as e:
            raise WorkerDiedError(
                f"{e}; the finished environments are kept in {builder.partial_dir}: "
                "rerun with --resume to continue"
            ) from None
    summary.seconds = time.perf_counter() - start
    summary.saturated_fraction = sat_sum / max(summary.envs, 1)

    written = sorted(builder.completed_envs())
    if not written:
        raise DatasetError(
            f"every episode diverged; nothing to write to {out} (check the payload ranges "
            "and the LQR settings for this robot)"
        )
    train, val = split_envs(written, config.val_fraction, config.seed)
    summary.train_envs, summary.val_envs = [int(e) for e in train], [int(e) for e in val]
    builder.finalize(train, val)
    return summary
