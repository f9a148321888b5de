"""What the arm tracks during a deploy: a scenario's episode or a reference file.

Reference files hold joint positions over time; velocities and accelerations come from a
cubic spline through them with clamped ends (zero velocity: the move to the start ends at
rest and the stop starts from the end), held at rest outside ``[0, t_end]``:

* ``.npz`` with arrays ``t`` (T,) [s] and ``q`` (T, nq) [rad];
* ``.csv`` with a header row ``t,<joint 1>,...,<joint nq>`` (any joint labels) and one row
  per sample, ``t`` in [s] and positions in [rad].

``t`` must be strictly increasing; it is shifted to start at 0. The spline starts and ends
at rest (clamped), so a file that starts at rest is tracked from rest.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cadelac.deploy.safety import SafetyLimits
from cadelac.errors import ConfigError
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec
from cadelac.scenarios import (
    PayloadEvent,
    Reference,
    ScenarioConfig,
    available_scenarios,
    make_episodes,
)

REFERENCE_SUFFIXES = (".npz", ".csv")


class ClampedSpline:
    """``q(t)`` through ``(t_i, q_i)`` with ``qd = 0`` at both ends; at rest outside."""

    def __init__(self, t: np.ndarray, q: np.ndarray) -> None:
        from scipy.interpolate import CubicSpline

        self.t0, self.t1 = float(t[0]), float(t[-1])
        self._spline = CubicSpline(t, q, axis=0, bc_type="clamped")

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.clip(t, self.t0, self.t1)
        q, qd, qdd = self._spline(tc), self._spline(tc, 1), self._spline(tc, 2)
        outside = (t < self.t0) | (t > self.t1)
        qd[outside] = 0.0
        qdd[outside] = 0.0
        return q, qd, qdd


@dataclass(frozen=True)
class DeployReference:
    """A reference with its duration and, for scenarios, the payload schedule."""

    name: str
    reference: Reference
    duration: float  # [s]
    payload: Payload = NO_PAYLOAD
    events: tuple[PayloadEvent, ...] = field(default=())
    env_id: int = 0
    traj_id: int = 0
    seed: int = 0
    time_scale: float = 1.0  # how many times slower than the source it is played

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.reference.evaluate(t)


def scenario_reference(
    scenario: str,
    spec: RobotSpec,
    *,
    episode: int = 0,
    duration: float | None = None,
    seed: int = 1,
) -> DeployReference:
    """Episode ``episode`` of an evaluation scenario (``lemniscate``: 0-2 = the 0.3/1.3/2.3 kg
    runs; ``pick-place``: 0; ``chirp``: env/trajectory in order)."""
    cfg = ScenarioConfig(envs=1, trajs=max(episode + 1, 1), seed=seed, duration=duration)
    episodes = make_episodes(scenario, spec, cfg)
    if not 0 <= episode < len(episodes):
        raise ConfigError(
            f"scenario {scenario!r} has episodes 0..{len(episodes) - 1}, got --episode {episode}"
        )
    ep = episodes[episode]
    return DeployReference(
        name=f"{scenario}[{episode}]",
        reference=ep.reference,
        duration=float(ep.duration),
        payload=ep.payload,
        events=tuple(ep.events),
        env_id=ep.env_id,
        traj_id=ep.traj_id,
        seed=ep.seed,
    )


def read_reference_file(path: Path, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """``(t, q)`` from a ``.npz`` or ``.csv`` reference file (see the module docstring)."""
    if not path.is_file():
        raise ConfigError(f"reference file {path} does not exist")
    if path.suffix == ".npz":
        with np.load(path) as f:
            if "t" not in f or "q" not in f:
                raise ConfigError(f"{path}: a .npz reference needs arrays 't' and 'q'")
            t, q = np.asarray(f["t"], dtype=float), np.asarray(f["q"], dtype=float)
    elif path.suffix == ".csv":
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
        if not rows or not rows[0] or rows[0][0].strip() != "t":
            raise ConfigError(f"{path}: a .csv reference needs a header row starting with 't'")
        try:
            data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
        except ValueError as exc:
            raise ConfigError(f"{path}: non-numeric value ({exc})") from None
        if data.ndim != 2 or data.shape[1] != len(rows[0]):
            raise ConfigError(f"{path}: every row needs {len(rows[0])} values")
        t, q = data[:, 0], data[:, 1:]
    else:
        raise ConfigError(f"reference files are {' or '.join(REFERENCE_SUFFIXES)}, got {path}")
    if q.ndim != 2 or q.shape[1] != nq or t.shape != (q.shape[0],):
        raise ConfigError(f"{path}: expected t (T,) and q (T, {nq}), got {t.shape} and {q.shape}")
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise ConfigError(f"{path}: t needs >= 2 strictly increasing samples")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise ConfigError(f"{path}: non-finite values")
    return t - t[0], q


def file_reference(
    path: Path, spec: RobotSpec, *, duration: float | None = None
) -> DeployReference:
    t, q = read_reference_file(Path(path), spec.nq)
    total = float(t[-1]) if duration is None else float(duration)
    if not total > 0:
        raise ConfigError("the reference must last > 0 s")
    return DeployReference(name=Path(path).name, reference=ClampedSpline(t, q), duration=total)


def load_reference(
    source: str,
    spec: RobotSpec,
    *,
    episode: int = 0,
    duration: float | None = None,
    seed: int = 1,
) -> DeployReference:
    """A scenario name (``lemniscate``, ``pick-place``, ``chirp``) or a reference file."""
    if source in available_scenarios():
        return scenario_reference(source, spec, episode=episode, duration=duration, seed=seed)
    p = Path(source)
    if p.suffix in REFERENCE_SUFFIXES:
        return file_reference(p, spec, duration=duration)
    raise ConfigError(
        f"--reference must be a scenario ({', '.join(available_scenarios())}) or a "
        f"{'/'.join(REFERENCE_SUFFIXES)} file, got {source!r}"
    )


VELOCITY_HEADROOM = 0.95
"""Suggested time scales keep a reference's peak speed at this fraction of the velocity
guard: the guard acts on the measured speed, which overshoots the reference while tracking,
so a reference whose peak sits right at the guard trips it."""


def peak_speed(
    ref: DeployReference, limits: SafetyLimits, *, dt: float = 1e-3
) -> tuple[float, int, float]:
    """``(r, j, t)``: the largest ``|qd_j(t)| / qd_max_j`` over the reference sampled every
    ``dt``, its joint (0-based) and time [s]; ``r = inf`` for a non-finite velocity."""
    t = np.arange(0.0, ref.duration + 1e-12, dt)
    _, qd, _ = ref.evaluate(t)
    ratio = np.abs(qd) / limits.qd_max
    if not np.all(np.isfinite(ratio)):
        return float("inf"), 0, 0.0
    i, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    return float(ratio[i, j]), int(j), float(t[i])


def needed_time_scale(peak_ratio: float, time_scale: float = 1.0, headroom: float = 1.0) -> float:
    """The smallest ``--time-scale`` (two decimals, rounded up) that brings a reference played
    at ``time_scale`` with peak ``r = max_j max_t |qd_j| / qd_max_j`` to at most ``headroom``
    of the guard: velocities scale as ``1 / s``, so ``s >= time_scale * r / headroom``.

    A 0.1 % allowance covers peaks between the 1 ms check samples, which move when the
    reference is stretched.
    """
    return math.ceil(time_scale * peak_ratio / headroom * 1.001 * 100.0 - 1e-9) / 100.0


def check_reference(
    ref: DeployReference, limits: SafetyLimits, *, dt: float = 1e-3, tail: float = 0.0
) -> None:
    """Refuse a reference that leaves the guarded position range or the velocity limits.

    Sampled every ``dt`` over ``[0, duration + tail]``. The tests are written as "inside"
    and negated, so a non-finite sample is refused, never passed. A reference that is too
    fast is refused with the ``--time-scale`` that would make it admissible
    (:func:`needed_time_scale`); the guard acts on the measured speed, which overshoots the
    reference while tracking, so that is a lower bound.
    """
    t = np.arange(0.0, ref.duration + tail + 1e-12, dt)
    q, qd, _ = ref.evaluate(t)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        raise ConfigError(f"reference {ref.name}: non-finite positions or velocities")
    lo, hi = limits.q_lo, limits.q_hi
    for name, bad in (("below", ~(q >= lo)), ("above", ~(q <= hi))):
        if np.any(bad):
            i, j = np.argwhere(bad)[0]
            bound = lo[j] if name == "below" else hi[j]
            raise ConfigError(
                f"reference {ref.name}: joint {j + 1} goes {name} the guarded limit "
                f"({q[i, j]:+.3f} vs {bound:+.3f} rad at t = {t[i]:.3f} s)"
            )
    ratio = np.abs(qd) / limits.qd_max
    if np.any(~(ratio <= 1.0)):
        i, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        r = float(ratio[i, j])
        least = needed_time_scale(r, ref.time_scale)
        advised = needed_time_scale(r, ref.time_scale, VELOCITY_HEADROOM)
        raise ConfigError(
            f"reference {ref.name}: joint {j + 1} needs {qd[i, j]:+.3f} rad/s at t = {t[i]:.3f} s, "
            f"{r:.3f}x the guarded {limits.qd_max[j]:.3f} rad/s; play it slower, e.g. "
            f"--time-scale {advised:g} (it needs at least {least:g}; the extra 5 % is for "
            "tracking overshoot)"
        )
