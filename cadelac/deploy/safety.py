"""Safety layer of the 1 kHz loop: torque clamp and rate limit, state guards, MPC watchdog.

Every command passes :class:`TorqueShaper` (inside the robot base class, so no backend can
bypass it): ``tau <- clip(tau, -tau_max, tau_max)`` then
``tau <- tau_prev + clip(tau - tau_prev, -dtau_max, dtau_max)`` per cycle (libfranka rejects
commands whose rate exceeds 1000 N·m/s, i.e. 1 N·m per 1 ms cycle).

:class:`StateGuard` stops *before* a limit: with ``q_pred = q + qd T_look`` it trips when
``q_pred`` leaves ``[q_min + margin, q_max - margin]``, when ``|qd| > f_v qd_hw`` or when the
tracking error ``|q_ref - q|`` exceeds a bound.

:class:`Watchdog` fades a stale MPC feed-forward: with ``a`` the age of the newest result
(robot time since the state it was computed from), the feed-forward in the robot's frame
(``tau_MPC - g_nom``) is scaled by ``s(a) = clip(1 - (a - a_stale) / T_decay, 0, 1)``, so the
command falls back to the robot's own gravity compensation plus the PD term; once ``s``
reaches 0 the motion is stopped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.errors import ConfigError
from cadelac.robot.spec import RobotSpec

HARDWARE_QD_MAX: dict[str, tuple[float, ...]] = {
    # Datasheet joint velocity limits [rad/s]; robots not listed use spec.qd_max.
    "panda": (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
    "fr3": (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
}

MAX_TORQUE_RATE = 1.0
"""Largest admissible command change per 1 ms cycle [N·m]: libfranka rejects commands whose
rate exceeds 1000 N·m/s."""
MAX_POSITION_MARGIN = 0.5  # [rad]
MAX_LOOKAHEAD = 0.5  # [s]
MAX_TRACKING_ERROR = 1.0  # [rad]
MAX_STALE_AFTER = 1.0  # [s]
MAX_DECAY_TIME = 1.0  # [s]


class UnsafeCommandError(RuntimeError):
    """A command that must never reach a robot (non-finite or of the wrong shape)."""


@dataclass(frozen=True)
class SafetyConfig:
    """Bounds of the deploy loop.

    Every field is checked finite and in its range at construction
    (:func:`~cadelac.config.check_fields`): a NaN limit would disarm the guard that compares
    against it (``x > nan`` is always false), an infinite one would switch it off.

    Attributes:
        torque_fraction: clamp at this fraction of the spec's torque limits, in (0, 1].
        torque_rate: largest change of the command per 1 ms cycle [N·m], in (0, 1]
            (libfranka's 1000 N·m/s).
        position_margin: stop this far inside the joint limits [rad], in [0, 0.5].
        lookahead: the position guard checks ``q + qd * lookahead`` [s], in [0, 0.5].
        velocity_fraction: stop above this fraction of the hardware velocity limits, (0, 1].
        max_tracking_error: stop when any ``|q_ref - q|`` exceeds it [rad], in (0, 1].
        stale_after: feed-forward age where the watchdog starts fading it [s], in [0, 1].
        decay_time: fade duration of a stale feed-forward, after which the motion stops [s],
            in [0, 1].
        stop_damping: joint damping of the controlled stop, ``tau = -D qd`` [N·m·s/rad],
            each in [0, 100].
        stop_velocity: the arm counts as at rest below this speed on every joint [rad/s],
            in (0, 0.5].
        stop_timeout: longest controlled stop [s], in (0, 10].
    """

    torque_fraction: float = bounded(1.0, gt=0.0, le=1.0)
    torque_rate: float = bounded(0.9, gt=0.0, le=MAX_TORQUE_RATE)
    position_margin: float = bounded(0.08, ge=0.0, le=MAX_POSITION_MARGIN)
    lookahead: float = bounded(0.05, ge=0.0, le=MAX_LOOKAHEAD)
    velocity_fraction: float = bounded(0.95, gt=0.0, le=1.0)
    max_tracking_error: float = bounded(0.35, gt=0.0, le=MAX_TRACKING_ERROR)
    stale_after: float = bounded(0.06, ge=0.0, le=MAX_STALE_AFTER)
    decay_time: float = bounded(0.1, ge=0.0, le=MAX_DECAY_TIME)
    stop_damping: tuple[float, ...] = bounded(
        (15.0, 15.0, 15.0, 15.0, 5.0, 5.0, 2.5), ge=0.0, le=100.0
    )
    stop_velocity: float = bounded(0.02, gt=0.0, le=0.5)
    stop_timeout: float = bounded(1.5, gt=0.0, le=10.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.stop_damping:
            raise ConfigError("stop_damping needs one value per joint, got none")


def _finite_array(name: str, value: object, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a read-only float array, refusing NaN/inf (by name) and a wrong shape."""
    a = np.array(value, dtype=float)  # a copy: later edits of the caller's array change nothing
    if shape is not None and a.shape != shape:
        raise ConfigError(f"{name} must have shape {shape}, got {a.shape}")
    if a.ndim != 1 or a.size == 0:
        raise ConfigError(f"{name} must be a non-empty vector, got shape {a.shape}")
    if np.any(np.isnan(a)):
        raise ConfigError(f"{name} must be finite, got NaN")
    if np.any(np.isinf(a)):
        raise ConfigError(f"{name} must be finite, got inf")
    a.setflags(write=False)
    return a


def _finite_scalar(name: str, value: object, lo: float, hi: float, *, lo_open: bool) -> float:
    """``value`` as a float in ``(lo, hi]`` (``lo_open``) or ``[lo, hi]``; NaN/inf by name."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if math.isnan(x):
        raise ConfigError(f"{name} must be finite, got NaN")
    if math.isinf(x):
        raise ConfigError(f"{name} must be finite, got {'inf' if x > 0 else '-inf'}")
    if (x <= lo if lo_open else x < lo) or x > hi:
        raise ConfigError(f"{name} must be in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {x:g}")
    return x


@dataclass(frozen=True)
class SafetyLimits:
    """The numeric bounds for one arm (arrays of shape (nq,)).

    Checked at construction, independently of :class:`SafetyConfig` (defence in depth: a
    limit built in code, or from a config that bypassed its checks, is refused the same
    way): every bound finite, ``tau_max > 0``, ``0 < dtau_max <= 1`` N·m per cycle,
    ``q_lo < q_hi``, ``qd_max > 0``, ``0 < max_tracking_error <= 1`` rad,
    ``0 <= lookahead <= 0.5`` s. The arrays are stored as read-only copies.
    """

    tau_max: np.ndarray  # [N·m]
    dtau_max: float  # [N·m per cycle]
    q_lo: np.ndarray  # guarded lower position bound [rad]
    q_hi: np.ndarray  # guarded upper position bound [rad]
    qd_max: np.ndarray  # guarded speed [rad/s]
    max_tracking_error: float  # [rad]
    lookahead: float  # [s]

    def __post_init__(self) -> None:
        tau_max = _finite_array("tau_max", self.tau_max)
        nq = (tau_max.size,)
        q_lo = _finite_array("q_lo", self.q_lo, nq)
        q_hi = _finite_array("q_hi", self.q_hi, nq)
        qd_max = _finite_array("qd_max", self.qd_max, nq)
        if np.any(tau_max <= 0):
            raise ConfigError(f"tau_max must be > 0 on every joint, got {tau_max}")
        if np.any(qd_max <= 0):
            raise ConfigError(f"qd_max must be > 0 on every joint, got {qd_max}")
        if np.any(q_lo >= q_hi):
            j = int(np.flatnonzero(q_lo >= q_hi)[0])
            raise ConfigError(
                f"the guarded position range of joint {j + 1} is empty "
                f"([{q_lo[j]:+.4f}, {q_hi[j]:+.4f}] rad)"
            )
        scalars = {
            "dtau_max": _finite_scalar(
                "dtau_max", self.dtau_max, 0.0, MAX_TORQUE_RATE, lo_open=True
            ),
            "max_tracking_error": _finite_scalar(
                "max_tracking_error", self.max_tracking_error, 0.0, MAX_TRACKING_ERROR, lo_open=True
            ),
            "lookahead": _finite_scalar(
                "lookahead", self.lookahead, 0.0, MAX_LOOKAHEAD, lo_open=False
            ),
        }
        arrays = {"tau_max": tau_max, "q_lo": q_lo, "q_hi": q_hi, "qd_max": qd_max}
        for k, v in {**arrays, **scalars}.items():
            object.__setattr__(self, k, v)

    @property
    def nq(self) -> int:
        return int(self.tau_max.size)

    @classmethod
    def for_robot(cls, spec: RobotSpec, config: SafetyConfig) -> SafetyLimits:
        """``q_lo/hi = q_min/max ± margin``, ``qd_max = f_v qd_hw``, ``tau_max = f_tau tau_lim``."""
        if not isinstance(config, SafetyConfig):
            raise ConfigError(f"safety settings must be a SafetyConfig, got {type(config)}")
        qd_hw = np.asarray(HARDWARE_QD_MAX.get(spec.name, spec.qd_max), dtype=float)
        # Checked again here: a config altered after construction (object.__setattr__) must
        # not reach the limits unchecked.
        margin = _finite_scalar(
            "position_margin", config.position_margin, 0.0, MAX_POSITION_MARGIN, lo_open=False
        )
        fraction = _finite_scalar("torque_fraction", config.torque_fraction, 0.0, 1.0, lo_open=True)
        vfrac = _finite_scalar(
            "velocity_fraction", config.velocity_fraction, 0.0, 1.0, lo_open=True
        )
        if len(config.stop_damping) < spec.nq:
            raise ConfigError(
                f"stop_damping has {len(config.stop_damping)} values, the {spec.name} has "
                f"{spec.nq} joints"
            )
        q_lo = spec.q_lower + margin
        q_hi = spec.q_upper - margin
        if np.any(q_lo >= q_hi):
            raise ConfigError(
                f"position_margin {margin:g} rad leaves no admissible range on some joint"
            )
        return cls(
            tau_max=spec.tau_limit * fraction,
            dtau_max=config.torque_rate,
            q_lo=q_lo,
            q_hi=q_hi,
            qd_max=qd_hw * vfrac,
            max_tracking_error=config.max_tracking_error,
            lookahead=config.lookahead,
        )


class ShapedTorque(NamedTuple):
    tau: np.ndarray  # what is sent [N·m]
    clamped: bool  # the magnitude clamp was active on some joint
    rate_limited: bool  # the rate limit was active on some joint


class TorqueShaper:
    """Magnitude clamp then per-cycle rate limit of the command (robot frame).

    Raises:
        ConfigError: at construction, a non-finite or non-positive ``tau_max``, or a
            ``dtau_max`` outside (0, 1] N·m per cycle (``inf`` would switch the rate limit
            off, NaN would make every command NaN).
    """

    def __init__(self, tau_max: np.ndarray, dtau_max: float) -> None:
        self.tau_max = _finite_array("tau_max", tau_max)
        if np.any(self.tau_max <= 0):
            raise ConfigError(f"tau_max must be > 0 on every joint, got {self.tau_max}")
        self.dtau_max = _finite_scalar("dtau_max", dtau_max, 0.0, MAX_TORQUE_RATE, lo_open=True)
        self._prev: np.ndarray | None = None

    def reset(self, tau: np.ndarray | None = None) -> None:
        """Forget the previous command (``None``: the next one is only clamped)."""
        if tau is None:
            self._prev = None
            return
        prev = np.asarray(tau, dtype=float).copy()
        if prev.shape != self.tau_max.shape or not np.all(np.isfinite(prev)):
            raise UnsafeCommandError(f"cannot rate-limit from the torque {prev}")
        self._prev = prev

    @property
    def previous(self) -> np.ndarray | None:
        return None if self._prev is None else self._prev.copy()

    def __call__(self, tau: np.ndarray) -> ShapedTorque:
        tau = np.asarray(tau, dtype=float)
        if tau.shape != self.tau_max.shape:
            raise UnsafeCommandError(f"torque of shape {tau.shape}, expected {self.tau_max.shape}")
        if not np.all(np.isfinite(tau)):
            raise UnsafeCommandError(f"non-finite torque command {tau}")
        out = np.clip(tau, -self.tau_max, self.tau_max)
        clamped = bool(np.any(out != tau))
        limited = False
        if self._prev is not None:
            step = np.clip(out - self._prev, -self.dtau_max, self.dtau_max)
            limited = bool(np.any(step != out - self._prev))
            out = self._prev + step
        # Unreachable with the limits checked above; kept so that no future change to the
        # arithmetic can let a non-finite or over-limit torque through.
        if not (np.all(np.isfinite(out)) and np.all(np.abs(out) <= self.tau_max + 1e-9)):
            raise UnsafeCommandError(f"shaped torque {out} outside ±{self.tau_max}")
        self._prev = out.copy()
        return ShapedTorque(out, clamped, limited)


class StateGuard:
    """Stops before a joint position or velocity limit, or on a large tracking error.

    Every test is written as "inside the admissible set" and negated (``~(|qd| <= qd_max)``,
    not ``|qd| > qd_max``), so a NaN anywhere trips the guard instead of passing it.
    """

    def __init__(self, limits: SafetyLimits) -> None:
        if not isinstance(limits, SafetyLimits):
            raise ConfigError(f"StateGuard needs SafetyLimits, got {type(limits).__name__}")
        self.limits = limits

    def check(self, q: np.ndarray, qd: np.ndarray, q_ref: np.ndarray | None) -> str | None:
        """``None`` when safe, else the reason to stop (``"position-guard: joint 4 ..."``)."""
        lim = self.limits
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        if q.shape != lim.q_lo.shape or qd.shape != lim.q_lo.shape:
            return f"state-guard: joint state of shape {q.shape}/{qd.shape}, expected {lim.nq}"
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return "state-guard: non-finite joint state"
        fast = np.flatnonzero(~(np.abs(qd) <= lim.qd_max))
        if fast.size:
            j = int(fast[0])
            return (
                f"velocity-guard: joint {j + 1} at {qd[j]:+.3f} rad/s "
                f"(limit {lim.qd_max[j]:.3f} rad/s)"
            )
        q_pred = q + qd * lim.lookahead
        out = np.flatnonzero(~((q_pred >= lim.q_lo) & (q_pred <= lim.q_hi)))
        if out.size:
            j = int(out[0])
            return (
                f"position-guard: joint {j + 1} at {q[j]:+.4f} rad heading to {q_pred[j]:+.4f}, "
                f"outside the guarded range [{lim.q_lo[j]:+.4f}, {lim.q_hi[j]:+.4f}] rad"
            )
        if q_ref is not None:
            q_ref = np.asarray(q_ref, dtype=float)
            if q_ref.shape != q.shape or not np.all(np.isfinite(q_ref)):
                return "tracking-guard: non-finite or misshaped reference"
            err = np.abs(q_ref - q)
            bad = np.flatnonzero(~(err <= lim.max_tracking_error))
            if bad.size:
                j = int(bad[0])
                return (
                    f"tracking-guard: joint {j + 1} is {err[j]:.3f} rad off the reference "
                    f"(limit {lim.max_tracking_error:.3f} rad)"
                )
        return None


class Watchdog:
    """Scale ``s(age)`` of the feed-forward: 1 while fresh, linear fade, 0 when expired.

    ``s(a) = clip(1 - (a - a_stale) / T_decay, 0, 1)`` with ``a`` the feed-forward's age [s];
    a NaN age counts as expired (``s = 0``), never as fresh.

    Raises:
        ConfigError: at construction, ``stale_after`` or ``decay_time`` non-finite or outside
            [0, 1] s (NaN would make every age "not stale", inf would never expire).
    """

    def __init__(self, stale_after: float, decay_time: float) -> None:
        self.stale_after = _finite_scalar(
            "stale_after", stale_after, 0.0, MAX_STALE_AFTER, lo_open=False
        )
        self.decay_time = _finite_scalar(
            "decay_time", decay_time, 0.0, MAX_DECAY_TIME, lo_open=False
        )

    def scale(self, age: float) -> float:
        """``clip(1 - (age - stale_after) / decay_time, 0, 1)``; ``age`` in [s] (inf: none)."""
        age = float(age)
        if not np.isfinite(age):
            return 0.0  # no result (inf) or a broken clock (NaN): no feed-forward
        if age <= self.stale_after:
            return 1.0
        if self.decay_time <= 0.0:
            return 0.0
        return float(np.clip(1.0 - (age - self.stale_after) / self.decay_time, 0.0, 1.0))

    def expired(self, age: float) -> bool:
        """``age > stale_after + decay_time``, and any NaN age."""
        return not float(age) <= self.stale_after + self.decay_time
