"""The results of a closed-loop evaluation as typed objects, and their file
``eval_results.json`` (format ``cadelac-eval-results``, documented in ``docs/eval_results.md``).

``cadelac eval`` and ``cadelac deploy`` build an :class:`EvalResults` and write
:meth:`EvalResults.to_json`; ``cadelac compare`` and the benchmark read files back with
:meth:`EvalResults.load`, which checks every documented key before anything uses it:

* counts are integers >= 0 (``true`` is not a count), metrics finite numbers >= 0 (NaN and
  inf are refused: a NaN end-effector error would make any controller look best or worst);
* per-joint lists have one entry per name of ``joint_names``;
* ``aggregate.diverged <= aggregate.episodes`` and ``episodes`` has ``aggregate.episodes``
  entries;
* the scenario, mode and controller are plain names, because they become file names and
  table rows of a report.

Each failure is one line naming the file and the key (``aggregate.ee_rmse``,
``episodes[2].position_rmse[3]``, ...). Keys beyond the format (deploy adds ``deploy``) are
kept in :attr:`EvalResults.extra` and written back unchanged.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cadelac.errors import CadelacError

RESULTS_FILE = "eval_results.json"
"""The results file of an evaluation or a deploy (its presence marks a complete one)."""

RESULTS_FORMAT = "cadelac-eval-results"
"""The ``format`` key of that file."""

RESULTS_VERSION = 1
"""Newest ``version`` of ``eval_results.json`` this code reads (and the one it writes)."""

#: Per-joint episode metrics [rad, rad/s, N·m, N·m] and the scalar end-effector error [m].
JOINT_METRICS = ("position_rmse", "velocity_rmse", "residual_rmse", "residual_rms_actual")
METRICS = (*JOINT_METRICS, "ee_rmse")

# Names that become file names (scenario, mode) or table rows (controller): no path
# separators, no Markdown/CSV structure, so a hostile file cannot write outside a report.
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")

_KNOWN_KEYS = (
    "format",
    "version",
    "cadelac_version",
    "controller",
    "scenario",
    "mode",
    "robot",
    "run_dir",
    "config",
    "joint_names",
    "aggregate",
    "intervals",
    "timing_ms",
    "solver_status",
    "wall_seconds",
    "episodes",
)


def _shown(value: Any) -> str:
    """A JSON value as a short phrase for an error line (containers by kind only)."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    text = json.dumps(value)  # null, true, "text", 1.5, NaN: as the file spells them
    return text if len(text) <= 60 else text[:57] + "..."


class _Check:
    """Type checks of one JSON document; every failure names the file and the key path."""

    def __init__(self, path: Path | str) -> None:
        self.path = path

    def fail(self, key: str, expected: str, value: Any) -> CadelacError:
        return CadelacError(f"{self.path}: '{key}' must be {expected}, got {_shown(value)}")

    def get(self, obj: Mapping[str, Any], key: str, where: str) -> Any:
        if key not in obj:
            raise CadelacError(f"{self.path}: missing key '{where}{key}'")
        return obj[key]

    def obj(self, obj: Mapping[str, Any], key: str, where: str = "") -> dict[str, Any]:
        v = self.get(obj, key, where)
        if not isinstance(v, dict):
            raise self.fail(where + key, "an object", v)
        return v

    def string(
        self, obj: Mapping[str, Any], key: str, where: str = "", *, name: bool = False
    ) -> str:
        v = self.get(obj, key, where)
        if not isinstance(v, str) or not v:
            raise self.fail(where + key, "a non-empty string", v)
        if name and not _NAME_RE.match(v):
            raise self.fail(where + key, "a name of letters, digits and _.+- (at most 64)", v)
        return v

    def integer(self, obj: Mapping[str, Any], key: str, where: str = "", *, lo: int = 0) -> int:
        v = self.get(obj, key, where)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise self.fail(where + key, f"an integer >= {lo}", v)
        return v

    def flag(self, obj: Mapping[str, Any], key: str, where: str = "") -> bool:
        v = self.get(obj, key, where)
        if not isinstance(v, bool):
            raise self.fail(where + key, "true or false", v)
        return v

    def number(self, obj: Mapping[str, Any], key: str, where: str = "") -> float:
        """A finite number >= 0 (every metric of the format is an RMSE, a time or a mass)."""
        return self._number(self.get(obj, key, where), where + key)

    def _number(self, v: Any, key: str) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(key, "a number", v)
        if not math.isfinite(v):
            raise CadelacError(f"{self.path}: '{key}' is {_shown(v)} (must be a finite number)")
        if v < 0:
            raise self.fail(key, "a number >= 0", v)
        return float(v)

    def numbers(
        self, obj: Mapping[str, Any], key: str, n: int, where: str = ""
    ) -> tuple[float, ...]:
        v = self.get(obj, key, where)
        if not isinstance(v, list) or len(v) != n:
            raise self.fail(where + key, f"a list of {n} numbers (one per joint)", v)
        return tuple(self._number(x, f"{where}{key}[{j}]") for j, x in enumerate(v))


@dataclass(frozen=True)
class EpisodeResult:
    """The metrics of one closed-loop episode (definitions in :mod:`cadelac.results.metrics`).

    Attributes:
        position_rmse, velocity_rmse: per joint ``sqrt(mean_t (x - x_ref)²)`` [rad, rad/s].
        residual_rmse: per joint ``sqrt(mean_t (tau_pred - tau_res)²)`` [N·m].
        residual_rms_actual: per joint RMS of the actual residual ``tau - tau_nom`` [N·m].
        ee_rmse: ``sqrt(mean_t ||p_ee - FK(q_ref)||²)`` [m].
        payload_mass: the episode's (largest) payload [kg].
        samples: control periods scored; a diverged episode is scored up to its last
            sample before the divergence.
    """

    name: str
    env_id: int
    traj_id: int
    payload_mass: float
    samples: int
    diverged: bool
    position_rmse: tuple[float, ...]
    velocity_rmse: tuple[float, ...]
    residual_rmse: tuple[float, ...]
    residual_rms_actual: tuple[float, ...]
    ee_rmse: float
    fallbacks: int = 0

    def metric(self, key: str) -> float | tuple[float, ...]:
        """One of :data:`METRICS` by name."""
        if key not in METRICS:
            raise KeyError(f"unknown episode metric {key!r} (one of {', '.join(METRICS)})")
        value: float | tuple[float, ...] = getattr(self, key)
        return value

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "env_id": self.env_id,
            "traj_id": self.traj_id,
            "payload_mass": self.payload_mass,
            "samples": self.samples,
            "diverged": self.diverged,
            **{k: list(getattr(self, k)) for k in JOINT_METRICS},
            "ee_rmse": self.ee_rmse,
            "fallbacks": self.fallbacks,
        }

    @classmethod
    def from_json(
        cls, obj: Any, nq: int, *, path: Path | str = "<results>", where: str = ""
    ) -> EpisodeResult:
        c = _Check(path)
        if not isinstance(obj, dict):
            raise c.fail(where[:-1] or "episode", "an object", obj)
        return cls(
            name=c.string(obj, "name", where),
            env_id=c.integer(obj, "env_id", where),
            traj_id=c.integer(obj, "traj_id", where),
            payload_mass=c.number(obj, "payload_mass", where),
            samples=c.integer(obj, "samples", where),
            diverged=c.flag(obj, "diverged", where),
            position_rmse=c.numbers(obj, "position_rmse", nq, where),
            velocity_rmse=c.numbers(obj, "velocity_rmse", nq, where),
            residual_rmse=c.numbers(obj, "residual_rmse", nq, where),
            residual_rms_actual=c.numbers(obj, "residual_rms_actual", nq, where),
            ee_rmse=c.number(obj, "ee_rmse", where),
            fallbacks=c.integer(obj, "fallbacks", where),
        )


@dataclass(frozen=True)
class Aggregate:
    """Means over episodes, diverged ones included (and counted), as the paper's tables."""

    episodes: int
    diverged: int
    fallbacks: int
    position_rmse: tuple[float, ...]
    velocity_rmse: tuple[float, ...]
    residual_rmse: tuple[float, ...]
    residual_rms_actual: tuple[float, ...]
    ee_rmse: float

    @property
    def diverged_fraction(self) -> float:
        return self.diverged / self.episodes if self.episodes else float("nan")

    def to_json(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "diverged": self.diverged,
            "fallbacks": self.fallbacks,
            **{k: list(getattr(self, k)) for k in JOINT_METRICS},
            "ee_rmse": self.ee_rmse,
        }

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], nq: int, c: _Check) -> Aggregate:
        w = "aggregate."
        n_eps = c.integer(obj, "episodes", w, lo=1)
        diverged = c.integer(obj, "diverged", w)
        if diverged > n_eps:
            raise c.fail("aggregate.diverged", f"<= aggregate.episodes = {n_eps}", diverged)
        return cls(
            episodes=n_eps,
            diverged=diverged,
            fallbacks=c.integer(obj, "fallbacks", w),
            position_rmse=c.numbers(obj, "position_rmse", nq, w),
            velocity_rmse=c.numbers(obj, "velocity_rmse", nq, w),
            residual_rmse=c.numbers(obj, "residual_rmse", nq, w),
            residual_rms_actual=c.numbers(obj, "residual_rms_actual", nq, w),
            ee_rmse=c.number(obj, "ee_rmse", w),
        )


@dataclass(frozen=True)
class TimingStats:
    """Percentiles of one per-decision time over all control steps [ms]; ``deadline_misses``
    counts the steps longer than the control period. NaN when no step was timed."""

    p50: float
    p99: float
    max: float
    mean: float
    deadline_misses: int = 0

    def to_json(self) -> dict[str, Any]:
        return {
            "p50": self.p50,
            "p99": self.p99,
            "max": self.max,
            "mean": self.mean,
            "deadline_misses": self.deadline_misses,
        }

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], c: _Check, where: str) -> TimingStats:
        return cls(
            p50=c.number(obj, "p50", where),
            p99=c.number(obj, "p99", where),
            max=c.number(obj, "max", where),
            mean=c.number(obj, "mean", where),
            deadline_misses=c.integer(obj, "deadline_misses", where),
        )


@dataclass(frozen=True)
class Timing:
    """A controller decision's time (``total``) and its model-evaluation share (``model``)."""

    total: TimingStats
    model: TimingStats
    deadline_ms: float

    def to_json(self) -> dict[str, Any]:
        return {
            "total": self.total.to_json(),
            "model": self.model.to_json(),
            "deadline_ms": self.deadline_ms,
        }

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], c: _Check) -> Timing:
        w = "timing_ms."
        total = TimingStats.from_json(c.obj(obj, "total", w), c, w + "total.")
        model = TimingStats.from_json(c.obj(obj, "model", w), c, w + "model.")
        deadline = c.number(obj, "deadline_ms", w)
        if deadline <= 0:
            raise c.fail("timing_ms.deadline_ms", "a period > 0 ms", obj["deadline_ms"])
        return cls(total, model, deadline)


@dataclass(frozen=True)
class EvalResults:
    """One controller on one scenario: the contents of an ``eval_results.json``.

    Attributes:
        config: the resolved evaluation (or deploy) config, as written.
        intervals: the bootstrap intervals of ``docs/eval_results.md`` as written, or None
            (older files lack them; ``compare`` recomputes its own from ``episodes``).
        extra: keys beyond the format (deploy's ``deploy``), kept and written back.
        source: the file this was read from (None when built in memory; not written).
    """

    controller: str
    scenario: str
    mode: str
    robot: str
    run_dir: str | None
    config: dict[str, Any]
    joint_names: tuple[str, ...]
    aggregate: Aggregate
    timing: Timing
    solver_status: dict[str, int]
    wall_seconds: float
    episodes: tuple[EpisodeResult, ...]
    intervals: dict[str, Any] | None = None
    cadelac_version: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    source: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        # As the file holds them (tuples become lists), so that results built in memory
        # equal the same results read back.
        object.__setattr__(self, "config", json.loads(json.dumps(self.config)))
        if self.intervals is not None:
            object.__setattr__(self, "intervals", json.loads(json.dumps(self.intervals)))

    @property
    def nq(self) -> int:
        return len(self.joint_names)

    @property
    def directory(self) -> Path | None:
        """The directory the file was read from (where its ``episodes.h5`` lies)."""
        return None if self.source is None else self.source.parent

    @property
    def key(self) -> tuple[str, str, str]:
        """(scenario, mode, controller): one table cell's identity in a comparison."""
        return self.scenario, self.mode, self.controller

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "format": RESULTS_FORMAT,
            "version": RESULTS_VERSION,
            "cadelac_version": self.cadelac_version,
            "controller": self.controller,
            "scenario": self.scenario,
            "mode": self.mode,
            "robot": self.robot,
            "run_dir": self.run_dir,
            "config": self.config,
            "joint_names": list(self.joint_names),
            "aggregate": self.aggregate.to_json(),
            "intervals": self.intervals,
            "timing_ms": self.timing.to_json(),
            "solver_status": dict(self.solver_status),
            "wall_seconds": self.wall_seconds,
            "episodes": [e.to_json() for e in self.episodes],
        }
        out.update(self.extra)
        return out

    @classmethod
    def from_json(cls, res: Any, path: Path | str = "<results>") -> EvalResults:
        """Check a parsed ``eval_results.json`` against the format (see the module docstring).

        Raises:
            CadelacError: one line naming ``path`` and the offending key.
        """
        c = _Check(path)
        if not isinstance(res, dict):
            raise CadelacError(
                f"{path}: must hold a JSON object (the eval results), got {_shown(res)}"
            )
        if res.get("format") != RESULTS_FORMAT:
            raise CadelacError(f"{path}: not a cadelac eval results file")
        version = c.integer(res, "version", lo=1)
        if version > RESULTS_VERSION:
            raise CadelacError(
                f"{path}: results version {version} is newer than supported {RESULTS_VERSION}; "
                "upgrade cadelac"
            )
        names = {key: c.string(res, key, name=True) for key in ("controller", "scenario", "mode")}
        run_dir = None if c.get(res, "run_dir", "") is None else c.string(res, "run_dir")
        joints = c.get(res, "joint_names", "")
        if (
            not isinstance(joints, list)
            or not joints
            or not all(isinstance(j, str) and j for j in joints)
        ):
            raise c.fail("joint_names", "a non-empty list of joint names", joints)
        nq = len(joints)
        agg = Aggregate.from_json(c.obj(res, "aggregate"), nq, c)
        timing = Timing.from_json(c.obj(res, "timing_ms"), c)
        statuses = c.obj(res, "solver_status")
        solver_status = {s: c.integer(statuses, s, "solver_status.") for s in statuses}
        wall = c.number(res, "wall_seconds")
        episodes = c.get(res, "episodes", "")
        if not isinstance(episodes, list) or len(episodes) != agg.episodes:
            raise c.fail(
                "episodes", f"a list of aggregate.episodes = {agg.episodes} episodes", episodes
            )
        eps = tuple(
            EpisodeResult.from_json(ep, nq, path=path, where=f"episodes[{i}].")
            for i, ep in enumerate(episodes)
        )
        intervals = res.get("intervals")
        if intervals is not None and not isinstance(intervals, dict):
            raise c.fail("intervals", "an object or null", intervals)
        return cls(
            controller=names["controller"],
            scenario=names["scenario"],
            mode=names["mode"],
            robot=c.string(res, "robot"),
            run_dir=run_dir,
            config=c.obj(res, "config"),
            joint_names=tuple(joints),
            aggregate=agg,
            timing=timing,
            solver_status=solver_status,
            wall_seconds=wall,
            episodes=eps,
            intervals=intervals,
            cadelac_version=c.string(res, "cadelac_version"),
            extra={k: v for k, v in res.items() if k not in _KNOWN_KEYS},
            source=Path(path) if not isinstance(path, Path) else path,
        )

    @classmethod
    def load(cls, path: Path) -> EvalResults:
        """Read and check ``path`` (an ``eval_results.json``, or a directory holding one).

        Raises:
            CadelacError: a missing, unreadable or non-JSON file, or one that breaks the
                format (see :meth:`from_json`).
        """
        f = path / RESULTS_FILE if path.is_dir() else path
        if not f.is_file():
            raise CadelacError(f"{path}: no {RESULTS_FILE} (is it a `cadelac eval` output?)")
        try:
            # NaN and Infinity are not JSON; Python's parser accepts them, from_json refuses
            # them by key.
            res = json.loads(f.read_text(encoding="utf-8"))
        except UnicodeDecodeError as exc:
            raise CadelacError(f"{f}: not valid JSON (not UTF-8 text: {exc.reason})") from None
        except ValueError as exc:
            raise CadelacError(f"{f}: not valid JSON ({exc})") from None
        except OSError as exc:
            raise CadelacError(f"{f}: cannot read it ({exc.strerror or exc})") from None
        return cls.from_json(res, f)
