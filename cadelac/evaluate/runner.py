"""``eval``: closed-loop evaluation of one controller on one scenario, parallel over episodes.

Writes into the output directory:

* ``eval_results.json`` — config, per-episode metrics, aggregates, timing (keys in
  ``docs/eval_results.md``);
* ``metrics.csv`` — one row per episode and joint;
* ``episodes.h5`` — every episode log in the project's dataset format (``kind = eval-log``).

While it runs, finished episodes are kept in ``episodes.partial/`` so that an interrupted
evaluation resumes where it stopped (:class:`EpisodeStore`).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadelac import __version__
from cadelac.config import bounded, check_fields
from cadelac.errors import CadelacError, ConfigError, RunDirError
from cadelac.evaluate.rollout import RolloutResult, RolloutSettings, rollout
from cadelac.executors import Executor, make_executor
from cadelac.io import DatasetAttrs, EpisodeRecord, open_dataset, write_log
from cadelac.io.atomic import write_text_atomic
from cadelac.policies import (
    PolicyContext,
    available_policies,
    check_policy_options,
    make_policy,
    policy_class,
)
from cadelac.procs import WorkerDiedError, deferred_interrupts, terminate_as_interrupt
from cadelac.results import (
    RESULTS_FILE,
    EpisodeResult,
    EvalResults,
    Timing,
    aggregate,
    episode_metrics,
    timing_stats,
)
from cadelac.results import summary as interval_summary
from cadelac.robot import NominalModel, get_robot
from cadelac.scenarios import EpisodeSpec, ScenarioConfig, available_scenarios, make_episodes
from cadelac.sim.world import ArmSim, SimConfig

CHUNK = 2
"""Episodes per task when tasks run in parallel: progress and storage stay fine-grained,
and a worker builds its controller once per task."""


@dataclass(frozen=True)
class EvalConfig:
    controller: str
    scenario: str = "chirp"
    robot: str = "panda"
    run_dir: str | None = None
    mode: str = "direct"
    scenario_config: ScenarioConfig = field(default_factory=ScenarioConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    horizon: int = bounded(12, ge=1, le=500)
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_fields(self)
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
        # Fail before any directory or episode is made (the policy would, much later).
        check_policy_options(
            self.controller, self.options, dt=self.sim.control_dt, horizon=self.horizon
        )
        if policy_class(self.controller).NEEDS_RUN and not self.run_dir:
            raise ConfigError(f"the {self.controller} controller needs --run DIR (a trained run)")
        if self.run_dir and not Path(self.run_dir).exists():
            raise RunDirError(f"no run directory or checkpoint at {self.run_dir}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class EvalShared:
    """What every task of one evaluation shares (an executor sends it to each worker once).

    Attributes:
        config: the evaluation.
        episodes: the scenario's episodes (references, payloads, seeds), built once here
            rather than in every worker (IK-based references take seconds).
        checkpoint: the trained run's best checkpoint file, read once (learned policies).
    """

    config: EvalConfig
    episodes: tuple[EpisodeSpec, ...]
    checkpoint: bytes | None = None


def _run_chunk(shared: EvalShared, indices: list[int]) -> list[RolloutResult]:
    """Run the episodes ``indices`` (one executor task). Each episode's simulator noise is
    seeded from the episode's own seed, so a result depends on nothing but its episode."""
    config = shared.config
    spec = get_robot(config.robot)
    nominal = NominalModel.for_world(spec, config.sim.world)
    episodes = shared.episodes
    context = PolicyContext(
        nominal=nominal,
        dt=config.sim.control_dt,
        horizon=config.horizon,
        run_dir=Path(config.run_dir) if config.run_dir else None,
        options=config.options,
        checkpoint=shared.checkpoint,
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
    results: EvalResults


def evaluate(
    config: EvalConfig,
    out_dir: Path,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    force: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> EvalOutput:
    """Run every episode of the scenario with the controller; write results into ``out_dir``.

    Each finished episode is stored at once in ``out_dir/episodes.partial/`` (see
    :class:`EpisodeStore`). An interrupted evaluation (Ctrl-C, SIGTERM, a kill, a crash)
    therefore keeps its finished episodes, and running it again with the same settings
    runs only the missing ones; the result files are the same as an uninterrupted run's
    (only the timing statistics and ``wall_seconds`` come from different runs). The worker
    processes end with this process, however it ends (:mod:`cadelac.procs`).

    Args:
        workers: processes, when no ``executor`` is given (then a process pool).
        executor: where the episodes run (one task per chunk of :data:`CHUNK` episodes);
            the results are bit for bit the same on every executor.
        force: overwrite existing results; discard stored episodes of an evaluation with
            other settings (stored episodes of these settings are always reused: they are
            what this run would compute).
        on_progress: called with (finished episodes, all episodes), kept ones included.

    Raises:
        RunDirError: results exist without ``force``; stored episodes of other settings
            without ``force``; an unusable ``run_dir``.
        KeyboardInterrupt: on Ctrl-C or SIGTERM, once the workers are stopped; its message
            says how many episodes are kept and how to continue.
        WorkerDiedError: a worker died more often than the executor retries (killed
            from outside, out of memory, a node lost); the message says the same.
    """
    if workers < 1:
        raise ConfigError("workers must be >= 1")
    if executor is None:
        executor = make_executor("process", workers=workers)
    out_dir = Path(out_dir)
    if (out_dir / RESULTS_FILE).exists() and not force:
        raise RunDirError(f"{out_dir} already holds {RESULTS_FILE}; pass --force or another --out")
    model_fp, checkpoint = _check_run_dir(config)
    spec = get_robot(config.robot)
    episodes = tuple(make_episodes(config.scenario, spec, config.scenario_config))
    n = len(episodes)
    attrs = DatasetAttrs(
        robot=config.robot,
        dt=config.sim.control_dt,
        joint_names=spec.joint_names,
        config=json.loads(json.dumps(config.to_dict())),
        seed=config.scenario_config.seed,
        kind="eval-log",
    )
    identity = {
        "cadelac_version": __version__,
        "config": attrs.config,
        "model_sha256": model_fp,
        "episodes": n,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    store = EpisodeStore(out_dir / PARTIAL_DIR, identity, attrs, force=force)
    finished = store.finished()
    todo = [i for i in range(n) if i not in finished]
    if finished and on_progress:
        on_progress(len(finished), n)
    start = time.perf_counter()

    def keep(indices: list[int], results: list[RolloutResult]) -> None:
        # A Ctrl-C now is acted on once these episodes are stored and reported.
        with deferred_interrupts():
            for i, r in zip(indices, results, strict=True):
                finished[i] = store.add(i, r)
            if on_progress:
                on_progress(len(finished), n)

    try:
        with terminate_as_interrupt(), executor:
            size = 1 if executor.slots <= 1 else CHUNK
            chunks = [todo[k : k + size] for k in range(0, len(todo), size)]
            executor.map(
                _run_chunk,
                [(c,) for c in chunks],
                lambda k, results: keep(chunks[k], results),
                shared=EvalShared(config, episodes, checkpoint),
            )
    except (KeyboardInterrupt, WorkerDiedError) as exc:
        raise type(exc)(
            (f"{exc}; " if isinstance(exc, WorkerDiedError) else "")
            + f"{len(finished)} of {n} episodes are kept in {store.path}: run the same "
            "command again to continue"
        ) from None
    wall = time.perf_counter() - start

    deadline = config.sim.control_dt * 1e3
    ordered = [finished[i] for i in range(n)]
    per_episode = [f.metrics for f in ordered]
    total = np.concatenate([f.total_ms for f in ordered]) if ordered else np.zeros(0)
    model = np.concatenate([f.model_ms for f in ordered]) if ordered else np.zeros(0)
    statuses: dict[str, int] = {}
    for f in ordered:
        for k, v in f.statuses.items():
            statuses[k] = statuses.get(k, 0) + v
    results = EvalResults(
        controller=config.controller,
        scenario=config.scenario,
        mode=config.mode,
        robot=config.robot,
        run_dir=config.run_dir,
        config=config.to_dict(),
        joint_names=tuple(spec.joint_names),
        aggregate=aggregate(per_episode),
        intervals=interval_summary(per_episode),
        timing=Timing(timing_stats(total, deadline), timing_stats(model, deadline), deadline),
        solver_status=statuses,
        wall_seconds=wall,
        episodes=tuple(per_episode),
        cadelac_version=__version__,
        source=out_dir / RESULTS_FILE,
    )
    # The log from the stored episodes (as a resumed run must), so that every run writes it
    # alike; eval_results.json last: its presence marks a complete evaluation.
    with deferred_interrupts():
        records = [store.record(i) for i in range(n)]
        write_log(out_dir / "episodes.h5", attrs, records, force=True)
        _write_csv(out_dir / "metrics.csv", per_episode, spec.joint_names)
        write_text_atomic(
            out_dir / RESULTS_FILE,
            json.dumps(results.to_json(), indent=2),
            hidden=True,
            error=RunDirError,
        )
        store.remove()
    return EvalOutput(out_dir, results)


def model_fingerprint(config: EvalConfig) -> str | None:
    """The SHA-256 of the checkpoint ``config``'s controller is built from (``None`` for a
    controller that uses no trained run); what ties stored results to their weights.

    Raises:
        RunDirError: an unusable ``run_dir``.
    """
    return _check_run_dir(config)[0]


def _check_run_dir(config: EvalConfig) -> tuple[str | None, bytes | None]:
    """Check ``config.run_dir`` before any work; the SHA-256 of the checkpoint it serves,
    and the checkpoint file's bytes (shared with every worker, which loads them instead of
    the file).

    For a controller built from a trained run (``NEEDS_RUN``: cadelac), it must be one
    ``cadelac train`` made, with a readable ``config.yaml`` and ``meta.json``
    (:meth:`RunDir.open`) and a best checkpoint, and one the policy's options can use
    (:meth:`~cadelac.policies.Policy.check_run`).
    The digest ties stored episodes to the weights that produced them, so a resumed
    evaluation never mixes episodes of two models.
    """
    # Only a controller built from a run loads it; the others ignore --run.
    if not config.run_dir or not policy_class(config.controller).NEEDS_RUN:
        return None, None
    p = Path(config.run_dir)
    if p.is_dir():
        from cadelac.io.rundir import RunDir, trained_robot

        arm = trained_robot(p)
        if arm is not None and arm != config.robot:
            raise RunDirError(
                f"{p} was trained for the '{arm}' arm; evaluating it on '{config.robot}' would "
                f"mix two arms' models (pass --robot {arm})"
            )
        policy_class(config.controller).check_run(p, dict(config.options or {}))
        p = RunDir.open(p).checkpoint_path("best")
    if not p.is_file():
        return None, None
    try:
        data = p.read_bytes()
    except OSError as e:
        raise RunDirError(f"checkpoint {p} cannot be read ({e.strerror or e})") from None
    return hashlib.sha256(data).hexdigest(), data


PARTIAL_DIR = "episodes.partial"
"""Sub-directory of the output directory holding the episodes an evaluation has finished."""

_PARTIAL_FORMAT = "cadelac-eval-partial"
_EPISODE_RE = re.compile(r"^ep_(\d{5})\.(json|h5)$")
# Temporary files of this module and of write_log (names differ; both hold ".tmp").
_TMP_RE = re.compile(r"^\.?(meta\.json|ep_\d{5}\.(json|h5))\.tmp")


@dataclass(frozen=True)
class FinishedEpisode:
    """What the results need of one finished episode (its log stays on disk)."""

    metrics: EpisodeResult  # computed from the in-memory (float64) record
    total_ms: np.ndarray
    model_ms: np.ndarray
    statuses: dict[str, int]


class EpisodeStore:
    """The finished episodes of one evaluation, each stored as soon as it finishes.

    Layout::

        <out>/episodes.partial/meta.json     what the episodes belong to (settings, version,
                                             model digest); checked before reuse
        <out>/episodes.partial/ep_00012.h5   the episode's log (dataset format, kind eval-log)
        <out>/episodes.partial/ep_00012.json its metrics, controller times, solver statuses

    Every file is written under a temporary name and renamed into place; the ``.json`` is
    written after the ``.h5``, so an episode counts as finished only when both are whole.
    Metrics are stored as computed from the in-memory record, so a resumed evaluation
    reports exactly what an uninterrupted one does. Stored episodes are plain HDF5 and JSON:
    nothing read back can execute code.

    Args:
        path: the directory.
        identity: what the episodes belong to; stored ones are reused only when it matches.
        attrs: file attributes of the episode logs.
        force: discard stored episodes whose identity differs (else refuse them).

    Raises:
        RunDirError: stored episodes of another identity or an unreadable ``meta.json``
            (without ``force``).
    """

    def __init__(
        self, path: Path, identity: dict[str, Any], attrs: DatasetAttrs, *, force: bool
    ) -> None:
        self.path = Path(path)
        self.attrs = attrs
        self.nq = len(attrs.joint_names)
        self.identity = {"format": _PARTIAL_FORMAT, "version": 1, **identity}
        meta = self.path / "meta.json"
        if self.path.exists():
            differ = self._differences(meta)
            if not differ:
                self._remove_temporaries()
                return
            if not force:
                count = len(self.finished())
                raise RunDirError(
                    f"{self.path} holds {count} finished episode(s) of an evaluation with other "
                    f"settings (differs in: {', '.join(differ)}); rerun with those settings to "
                    "finish it, or pass --force to discard them"
                )
            self.remove()
        self.path.mkdir(parents=True, exist_ok=True)
        write_text_atomic(
            meta,
            json.dumps(self.identity, indent=2, sort_keys=True),
            hidden=True,
            error=RunDirError,
        )

    def _differences(self, meta: Path) -> list[str]:
        from cadelac.io.rundir import diff_configs

        try:
            stored = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            return [f"meta.json unreadable ({e.__class__.__name__})"]
        if not isinstance(stored, dict):
            return ["meta.json is not a JSON object"]
        return diff_configs(stored, self.identity)

    def _remove_temporaries(self) -> None:
        # Left by a run killed mid-write; never complete, always safe to delete.
        for p in self.path.iterdir():
            if _TMP_RE.match(p.name):
                p.unlink(missing_ok=True)

    def _files(self, index: int) -> tuple[Path, Path]:
        return self.path / f"ep_{index:05d}.h5", self.path / f"ep_{index:05d}.json"

    def finished(self) -> dict[int, FinishedEpisode]:
        """The stored episodes by index (those whose two files are whole)."""
        out: dict[int, FinishedEpisode] = {}
        if not self.path.is_dir():
            return out
        for p in sorted(self.path.glob("ep_*.json")):
            m = _EPISODE_RE.match(p.name)
            if not m or not self._files(int(m.group(1)))[0].is_file():
                continue
            try:
                d = json.loads(p.read_text(encoding="utf-8"))
                ep = FinishedEpisode(
                    metrics=EpisodeResult.from_json(d["metrics"], self.nq, path=p),
                    total_ms=np.asarray(d["total_ms"], dtype=np.float64),
                    model_ms=np.asarray(d["model_ms"], dtype=np.float64),
                    statuses={str(k): int(v) for k, v in dict(d["statuses"]).items()},
                )
            except (OSError, ValueError, KeyError, TypeError, CadelacError):
                continue  # not whole: the episode is run again
            out[int(m.group(1))] = ep
        return out

    def add(self, index: int, result: RolloutResult) -> FinishedEpisode:
        """Store one finished episode: its log, then its metrics (the completion mark)."""
        h5, js = self._files(index)
        write_log(h5, self.attrs, [result.record], force=True)
        ep = FinishedEpisode(
            metrics=episode_metrics(result.record, result.diverged),
            total_ms=np.asarray(result.total_ms, dtype=np.float64),
            model_ms=np.asarray(result.model_ms, dtype=np.float64),
            statuses={str(k): int(v) for k, v in result.statuses.items()},
        )
        doc = {
            "metrics": ep.metrics.to_json(),
            "total_ms": ep.total_ms.tolist(),
            "model_ms": ep.model_ms.tolist(),
            "statuses": ep.statuses,
        }
        write_text_atomic(js, json.dumps(doc), hidden=True, error=RunDirError)
        return ep

    def record(self, index: int) -> EpisodeRecord:
        """The stored log of episode ``index``."""
        h5 = self._files(index)[0]
        with open_dataset(h5) as ds:
            return ds.episode(ds.episode_names[0])

    def remove(self) -> None:
        """Delete the files this class writes, then the directory if nothing else is left.

        A file someone else put there is kept (with the directory): deleting only what this
        class wrote can never lose anyone's work.
        """
        if not self.path.is_dir():
            return
        for p in self.path.iterdir():
            if p.name == "meta.json" or _EPISODE_RE.match(p.name) or _TMP_RE.match(p.name):
                p.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self.path.rmdir()


def _write_csv(path: Path, episodes: list[EpisodeResult], joints: tuple[str, ...]) -> None:
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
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
                    e.name,
                    e.env_id,
                    e.traj_id,
                    e.payload_mass,
                    e.diverged,
                    name,
                    e.position_rmse[j],
                    e.velocity_rmse[j],
                    e.residual_rmse[j],
                    e.ee_rmse,
                ]
            )
    write_text_atomic(path, buf.getvalue(), hidden=True, error=RunDirError)
