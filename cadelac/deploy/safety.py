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

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cadelac.errors import ConfigError
from cadelac.robot.spec import RobotSpec

HARDWARE_QD_MAX: dict[str, tuple[float, ...]] = {
    # Datasheet joint velocity limits [rad/s]; robots not listed use spec.qd_max.
    "panda": (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
    "fr3": (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
}


class UnsafeCommandError(RuntimeError):
    """A command that must never reach a robot (non-finite or of the wrong shape)."""


@dataclass(frozen=True)
class SafetyConfig:
    """Bounds of the deploy loop.

    Attributes:
        torque_fraction: clamp at this fraction of the spec's torque limits.
        torque_rate: largest change of the command per 1 ms cycle [N·m].
        position_margin: stop this far inside the joint limits [rad].
        lookahead: the position guard checks ``q + qd * lookahead`` [s].
        velocity_fraction: stop above this fraction of the hardware velocity limits.
        max_tracking_error: stop when any ``|q_ref - q|`` exceeds it [rad].
        stale_after: feed-forward age where the watchdog starts fading it [s].
        decay_time: fade duration of a stale feed-forward, after which the motion stops [s].
        stop_damping: joint damping of the controlled stop, ``tau = -D qd`` [N·m·s/rad].
        stop_velocity: the arm counts as at rest below this speed on every joint [rad/s].
        stop_timeout: longest controlled stop [s].
    """

    torque_fraction: float = 1.0
    torque_rate: float = 0.9
    position_margin: float = 0.08
    lookahead: float = 0.05
    velocity_fraction: float = 0.95
    max_tracking_error: float = 0.35
    stale_after: float = 0.06
    decay_time: float = 0.1
    stop_damping: tuple[float, ...] = (15.0, 15.0, 15.0, 15.0, 5.0, 5.0, 2.5)
    stop_velocity: float = 0.02
    stop_timeout: float = 1.5

    def __post_init__(self) -> None:
        if not 0.0 < self.torque_fraction <= 1.0:
            raise ConfigError("torque_fraction must be in (0, 1]")
        if not self.torque_rate > 0.0:
            raise ConfigError("torque_rate must be > 0 N·m per cycle")
        if not 0.0 < self.velocity_fraction <= 1.0:
            raise ConfigError("velocity_fraction must be in (0, 1]")
        for name in (
            "position_margin",
            "lookahead",
            "stale_after",
            "decay_time",
            "stop_velocity",
        ):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"{name} must be >= 0")
        if not self.max_tracking_error > 0.0 or not self.stop_timeout > 0.0:
            raise ConfigError("max_tracking_error and stop_timeout must be > 0")
        if any(d < 0 for d in self.stop_damping):
            raise ConfigError("stop_damping must be >= 0")


@dataclass(frozen=True)
class SafetyLimits:
    """The numeric bounds for one arm (arrays of shape (nq,))."""

    tau_max: np.ndarray  # [N·m]
    dtau_max: float  # [N·m per cycle]
    q_lo: np.ndarray  # guarded lower position bound [rad]
    q_hi: np.ndarray  # guarded upper position bound [rad]
    qd_max: np.ndarray  # guarded speed [rad/s]
    max_tracking_error: float  # [rad]
    lookahead: float  # [s]

    @classmethod
    def for_robot(cls, spec: RobotSpec, config: SafetyConfig) -> SafetyLimits:
        qd_hw = np.asarray(HARDWARE_QD_MAX.get(spec.name, spec.qd_max), dtype=float)
        q_lo = spec.q_lower + config.position_margin
        q_hi = spec.q_upper - config.position_margin
        if np.any(q_lo >= q_hi):
            raise ConfigError("position_margin leaves no admissible range on some joint")
        return cls(
            tau_max=spec.tau_limit * config.torque_fraction,
            dtau_max=config.torque_rate,
            q_lo=q_lo,
            q_hi=q_hi,
            qd_max=qd_hw * config.velocity_fraction,
            max_tracking_error=config.max_tracking_error,
            lookahead=config.lookahead,
        )


class ShapedTorque(NamedTuple):
    tau: np.ndarray  # what is sent [N·m]
    clamped: bool  # the magnitude clamp was active on some joint
    rate_limited: bool  # the rate limit was active on some joint


class TorqueShaper:
    """Magnitude clamp then per-cycle rate limit of the command (robot frame)."""

    def __init__(self, tau_max: np.ndarray, dtau_max: float) -> None:
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.dtau_max = float(dtau_max)
        self._prev: np.ndarray | None = None

    def reset(self, tau: np.ndarray | None = None) -> None:
        """Forget the previous command (``None``: the next one is only clamped)."""
        self._prev = None if tau is None else np.asarray(tau, dtype=float).copy()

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
        self._prev = out.copy()
        return ShapedTorque(out, clamped, limited)


class StateGuard:
    """Stops before a joint position or velocity limit, or on a large tracking error."""

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits

    def check(self, q: np.ndarray, qd: np.ndarray, q_ref: np.ndarray | None) -> str | None:
        """``None`` when safe, else the reason to stop (``"position-guard: joint 4 ..."``)."""
        lim = self.limits
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return "state-guard: non-finite joint state"
        fast = np.flatnonzero(np.abs(qd) > lim.qd_max)
        if fast.size:
            j = int(fast[0])
            return (
                f"velocity-guard: joint {j + 1} at {qd[j]:+.3f} rad/s "
                f"(limit {lim.qd_max[j]:.3f} rad/s)"
            )
        q_pred = q + qd * lim.lookahead
        out = np.flatnonzero((q_pred < lim.q_lo) | (q_pred > lim.q_hi))
        if out.size:
            j = int(out[0])
            return (
                f"position-guard: joint {j + 1} at {q[j]:+.4f} rad heading to {q_pred[j]:+.4f}, "
                f"outside the guarded range [{lim.q_lo[j]:+.4f}, {lim.q_hi[j]:+.4f}] rad"
            )
        if q_ref is not None:
            err = np.abs(q_ref - q)
            bad = np.flatnonzero(err > lim.max_tracking_error)
            if bad.size:
                j = int(bad[0])
                return (
                    f"tracking-guard: joint {j + 1} is {err[j]:.3f} rad off the reference "
                    f"(limit {lim.max_tracking_error:.3f} rad)"
                )
        return None


class Watchdog:
    """Scale ``s(age)`` of the feed-forward: 1 while fresh, linear fade, 0 when expired."""

    def __init__(self, stale_after: float, decay_time: float) -> None:
        self.stale_after = float(stale_after)
        self.decay_time = float(decay_time)

    def scale(self, age: float) -> float:
        """``clip(1 - (age - stale_after) / decay_time, 0, 1)``; ``age`` in [s] (inf: none)."""
        if age <= self.stale_after:
            return 1.0
        if self.decay_time <= 0.0 or not np.isfinite(age):
            return 0.0
        return float(np.clip(1.0 - (age - self.stale_after) / self.decay_time, 0.0, 1.0))

    def expired(self, age: float) -> bool:
        return age > self.stale_after + self.decay_time
