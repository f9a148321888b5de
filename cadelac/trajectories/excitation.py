"""Excitation references: the paper's 5th-order Fourier series (eq. 8).

.. math::
    q_{ref}(t) = q_0 + \\sum_{i=1}^{n} \\frac{a_i}{i\\omega}\\sin(i\\omega t)
                 - \\frac{b_i}{i\\omega}\\cos(i\\omega t),\\qquad \\omega = 2\\pi/T_e

with analytic ``qd_ref`` and ``qdd_ref``. Coefficients are drawn uniformly in ``±range`` per
joint; a joint whose draw leaves the position limits (with a margin) or exceeds the velocity
bound anywhere on the period is **resampled** (joints are independent, so rejection is per
joint and cheap). After ``max_tries`` failed draws the last draw is **rescaled** towards
``q0`` until it fits, so generation always terminates. Both are recorded in ``info``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.errors import ConfigError
from cadelac.robot.spec import RobotSpec

PAPER_COEFF_RANGE = (0.20, 0.35, 0.58, 0.30, 0.58, 0.38, 0.58)


@dataclass(frozen=True)
class FourierTrajectory:
    """A periodic joint reference; arrays ``a``, ``b`` of shape (order, nq) [rad/s]."""

    a: np.ndarray
    b: np.ndarray
    q0: np.ndarray
    period: float
    resampled: tuple[int, ...] = field(default=())  # draws needed per joint
    rescaled: tuple[bool, ...] = field(default=())

    @property
    def order(self) -> int:
        return int(self.a.shape[0])

    @property
    def omega(self) -> float:
        return 2.0 * np.pi / self.period

    def _harmonics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = np.arange(1, self.order + 1, dtype=float)
        w = i * self.omega  # (order,)
        arg = np.outer(np.atleast_1d(t), w)  # (T, order)
        return np.sin(arg), np.cos(arg), w

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_ref, qd_ref, qdd_ref)`` at times ``t`` (T,), each (T, nq) [rad, rad/s, rad/s²]."""
        s, c, w = self._harmonics(np.asarray(t, dtype=float))
        q = self.q0 + s @ (self.a / w[:, None]) - c @ (self.b / w[:, None])
        qd = c @ self.a + s @ self.b
        qdd = -s @ (self.a * w[:, None]) + c @ (self.b * w[:, None])
        return q, qd, qdd


@dataclass(frozen=True)
class ExcitationConfig:
    """Sampling settings of :func:`sample_excitation` (the paper's data-collection table)."""

    order: int = bounded(5, ge=1, le=100)
    period: float = bounded(10.0, gt=0.0, le=3600.0)  # T_e [s]
    # |a_i|, |b_i| bounds [rad/s]
    coeff_range: tuple[float, ...] = bounded(PAPER_COEFF_RANGE, ge=0.0, le=100.0)
    qd_limit: float = bounded(2.0, gt=0.0, le=100.0)  # |qd_ref| < qd_limit [rad/s]
    # distance kept from the joint limits [rad]
    position_margin: float = bounded(0.05, ge=0.0, le=1.0)
    max_tries: int = bounded(200, ge=1, le=1_000_000)

    def __post_init__(self) -> None:
        check_fields(self)


def _fits(q: np.ndarray, qd: np.ndarray, lo: float, hi: float, qd_limit: float) -> bool:
    return bool(q.min() > lo and q.max() < hi and np.abs(qd).max() < qd_limit)


def sample_excitation(
    spec: RobotSpec,
    rng: np.random.Generator,
    config: ExcitationConfig | None = None,
    q0: np.ndarray | None = None,
) -> FourierTrajectory:
    """Draw one excitation trajectory about ``q0`` (default: the robot's home pose)."""
    cfg = config or ExcitationConfig()
    if len(cfg.coeff_range) != spec.nq:
        raise ConfigError(f"coeff_range needs {spec.nq} entries, got {len(cfg.coeff_range)}")
    q0 = spec.q_home.copy() if q0 is None else np.asarray(q0, dtype=float)
    lo = spec.q_lower + cfg.position_margin
    hi = spec.q_upper - cfg.position_margin
    if np.any(q0 <= lo) or np.any(q0 >= hi):
        raise ConfigError("q0 must lie inside the joint limits (with the position margin)")
    # A dense grid over one period: the series is band-limited to `order` harmonics, so
    # 100 points per harmonic period bounds the sampling error of the extrema far below
    # the margin.
    t = np.linspace(0.0, cfg.period, 100 * cfg.order + 1)
    a = np.zeros((cfg.order, spec.nq))
    b = np.zeros((cfg.order, spec.nq))
    tries: list[int] = []
    rescaled: list[bool] = []
    w = np.arange(1, cfg.order + 1) * (2.0 * np.pi / cfg.period)
    s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
    for j in range(spec.nq):
        r = cfg.coeff_range[j]
        for k in range(1, cfg.max_tries + 1):
            aj = rng.uniform(-r, r, cfg.order)
            bj = rng.uniform(-r, r, cfg.order)
            qj = q0[j] + s @ (aj / w) - c @ (bj / w)
            qdj = c @ aj + s @ bj
            if _fits(qj, qdj, lo[j], hi[j], cfg.qd_limit):
                tries.append(k)
                rescaled.append(False)
                break
        else:
            # Position and velocity are linear in (a, b): shrink until both fit.
            dev = np.abs(qj - q0[j]).max()
            room = min(q0[j] - lo[j], hi[j] - q0[j])
            scale = 0.95 * min(room / max(dev, 1e-12), cfg.qd_limit / max(np.abs(qdj).max(), 1e-12))
            aj, bj = aj * min(scale, 1.0), bj * min(scale, 1.0)
            tries.append(cfg.max_tries)
            rescaled.append(True)
        a[:, j], b[:, j] = aj, bj
    return FourierTrajectory(a, b, q0, cfg.period, tuple(tries), tuple(rescaled))
