"""Controller settings: the paper's controller-parameter table (Appendix B) as defaults.

N = 12, dt = 20 ms (50 Hz), x = [qd, q]:
Q = diag(100·1_4, 50·1_3 | 1e3·1_4, 500·1_3)   (velocities first, then positions)
R = diag(0.2·1_4, 1.0·1_3)
tau_max = -tau_min = [87, 87, 87, 87, 12, 12, 12] N·m
Q_EKF = diag(1_7, 0.1·1_7, 100·1_3),  R_EKF = 0.01·1_14
Kp = [10, 10, 10, 10, 5, 5, 2],  Kd = [2.5, 2.5, 2.5, 2.5, 1.5, 1.5, 1.5]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from cadelac.codegen.build import BuildOptions
from cadelac.config import bounded, check_fields
from cadelac.errors import ConfigError

TorqueCost = Literal["absolute", "feedforward"]
ResidualSensitivity = Literal["exact", "frozen"]
ResidualWeights = Literal["parameter", "constant"]
ResidualProjection = Literal["none", "flange"]

PAPER_Q_VELOCITY = (100.0,) * 4 + (50.0,) * 3
PAPER_Q_POSITION = (1e3,) * 4 + (500.0,) * 3
PAPER_R = (0.2,) * 4 + (1.0,) * 3
PAPER_KP: tuple[float, ...] = (10.0, 10.0, 10.0, 10.0, 5.0, 5.0, 2.0)
"""Feedback stiffness Kp [N·m/rad] of the 1 kHz law (paper, Appendix B); also the MPC's
PD fallback. The one definition: :mod:`cadelac.policies.law` uses it."""
PAPER_KD: tuple[float, ...] = (2.5, 2.5, 2.5, 2.5, 1.5, 1.5, 1.5)
"""Feedback damping Kd [N·m·s/rad] of the 1 kHz law (paper, Appendix B); also the MPC's
PD fallback."""


def _positive(name: str, values: tuple[float, ...], allow_zero: bool = False) -> None:
    a = np.asarray(values, dtype=float)
    bad = ~np.isfinite(a) | ((a < 0) if allow_zero else (a <= 0))
    if a.ndim != 1 or bad.any():
        raise ConfigError(f"{name} must be finite and {'>=' if allow_zero else '>'} 0: {values}")


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the SQP-RTI tracking MPC.

    Attributes:
        horizon: number of intervals N.
        dt: interval length = control period [s].
        q_weight_velocity, q_weight_position: diagonal of Q on qd [1/(rad/s)²] and on q
            [1/rad²]; the same Q weights the terminal state.
        r_weight: diagonal of R [1/(N·m)²].
        tau_max: symmetric torque bound [N·m]; ``None`` = the robot spec's limits.
        torque_cost: ``"feedforward"`` penalises ``u - u_ref`` with ``u_ref`` the model's
            inverse dynamics of the reference; ``"absolute"`` penalises ``u`` (the paper's
            Eq. (8) taken literally). :mod:`cadelac.control.mpc` says why feedforward is the
            default (far lower tracking error on the unloaded arm, asserted in the tests).
        integrator_steps: RK4 steps per interval.
        residual_sensitivity: ``"frozen"`` (default): the residual's Jacobian once per
            interval, at its start, reused at the 4 RK4 points (values, hence the defects
            and the RTI fixed point's feasibility, stay exact): much faster CaDeLaC steps,
            torques close to ``"exact"`` (the exact RK4 sensitivities, checked against
            finite differences in the tests; ``bench/bench_sensitivity.py`` compares).
        residual_jacobian_stride: with ``"frozen"``, evaluate the residual's Jacobian at the
            start of every s-th interval only (0, s, 2s, ...) and reuse it for the s
            intervals from there; ``None`` (default) or ``s >= horizon``: once per step, at
            the measured state, so a CaDeLaC step costs little more than the residual's
            values at the RK4 points. The torques stay close to ``"exact"`` and the tracking
            error about the same (``bench/bench_sensitivity.py --run runs/demo/run``).
        residual_inertia_scale: factor ``beta`` on the learned inertia inside the MPC's model,
            ``(H + beta H~) qdd = tau - c - g - c~ - g~ - d~`` (1 = the paper). Underestimating an
            inertia only slows the response; overestimating it by more than the true inertia
            makes a 50 Hz loop oscillate with growing amplitude, which a context-conditioned
            H~ learned from few payloads can do for light payloads.
        residual_projection: ``"none"`` (default): the paper's form, the residual as
            learned. ``"flange"`` uses it as ``P tau~(q, qd, beta P a)`` with ``P(q)`` the
            orthogonal projector onto ``range(J_flangeᵀ)`` (the torques a wrench at the
            flange makes): exact for any rigid payload (``P ΔH P = ΔH``), but it also drops
            what a residual learned of the joints' friction, which no flange wrench makes.
            In the ideal world (no friction) it helps joint 1; in the realistic world, the
            default, it hurts it (the figures are in the README, "Realistic-world
            benchmark"). It needs a model trained with the self-motion prior
            (``TrainConfig.self_motion_penalty``).
        residual_weights: ``"parameter"`` (default): the residual DeLaN's weights are an
            input of the compiled model code, so its library (and cache key) depends on
            the architecture only and a retrained model starts from the cache instead of
            recompiling; the iteration time is about that of ``"constant"`` (see
            ``bench/bench_mpc.py``). ``"constant"`` bakes the weights into the C code (one
            library per trained model). A residual given only as functions (no weights)
            stays constant.
        first_iterations: SQP iterations on the first step after a reset (cold start).
        qp_mode, qp_max_iter, qp_tol: HPIPM's mode ("speed_abs", "speed", "balance",
            "robust"), iteration limit and residual tolerance (None: the mode's default;
            1e-8 on this cost scale does not converge in 50 iterations).
        fallback_kp, fallback_kd: PD gains of the gravity-compensation fallback
            [N·m/rad], [N·m·s/rad] (the paper's 1 kHz regularising gains).
        build: how model code is generated and compiled.
    """

    horizon: int = bounded(12, ge=1, le=500)
    dt: float = bounded(0.02, gt=0.0, le=1.0)
    q_weight_velocity: tuple[float, ...] = bounded(PAPER_Q_VELOCITY, gt=0.0, le=1e12)
    q_weight_position: tuple[float, ...] = bounded(PAPER_Q_POSITION, gt=0.0, le=1e12)
    r_weight: tuple[float, ...] = bounded(PAPER_R, gt=0.0, le=1e12)
    tau_max: tuple[float, ...] | None = bounded(None, gt=0.0, le=1e4)
    torque_cost: TorqueCost = "feedforward"
    integrator_steps: int = bounded(1, ge=1, le=100)
    residual_sensitivity: ResidualSensitivity = "frozen"
    residual_jacobian_stride: int | None = bounded(None, ge=1, le=500)
    residual_weights: ResidualWeights = "parameter"
    residual_inertia_scale: float = bounded(1.0, ge=0.0, le=1.0)
    residual_projection: ResidualProjection = "none"
    first_iterations: int = bounded(3, ge=1, le=1000)
    qp_mode: str = "speed"
    qp_max_iter: int = bounded(50, ge=1, le=100_000)
    qp_tol: float | None = bounded(None, gt=0.0, le=1.0)
    fallback_kp: tuple[float, ...] = bounded(PAPER_KP, ge=0.0, le=1e5)
    fallback_kd: tuple[float, ...] = bounded(PAPER_KD, ge=0.0, le=1e4)
    build: BuildOptions = field(default_factory=BuildOptions)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.torque_cost not in ("absolute", "feedforward"):
            raise ConfigError(
                f"torque_cost must be 'absolute' or 'feedforward': {self.torque_cost}"
            )
        if self.residual_sensitivity not in ("exact", "frozen"):
            raise ConfigError(
                f"residual_sensitivity must be exact|frozen: {self.residual_sensitivity}"
            )
        if self.residual_projection not in ("none", "flange"):
            raise ConfigError(
                f"residual_projection must be none|flange: {self.residual_projection}"
            )
        if self.residual_weights not in ("parameter", "constant"):
            raise ConfigError(
                f"residual_weights must be parameter|constant: {self.residual_weights}"
            )
        if self.qp_mode not in ("speed_abs", "speed", "balance", "robust"):
            raise ConfigError(f"unknown HPIPM mode {self.qp_mode!r}")
        _positive("q_weight_velocity", self.q_weight_velocity)
        _positive("q_weight_position", self.q_weight_position)
        _positive("r_weight", self.r_weight)
        _positive("fallback_kp", self.fallback_kp, allow_zero=True)
        _positive("fallback_kd", self.fallback_kd, allow_zero=True)
        if self.tau_max is not None:
            _positive("tau_max", self.tau_max)
        n = len(self.r_weight)
        for name in ("q_weight_velocity", "q_weight_position", "fallback_kp", "fallback_kd"):
            if len(getattr(self, name)) != n:
                raise ConfigError(f"{name} has {len(getattr(self, name))} entries, expected {n}")
        if self.tau_max is not None and len(self.tau_max) != n:
            raise ConfigError(f"tau_max has {len(self.tau_max)} entries, expected {n}")

    @property
    def jacobian_stride(self) -> int:
        """The residual-Jacobian stride in intervals (``horizon`` for once per step)."""
        s = self.residual_jacobian_stride
        return self.horizon if s is None else min(s, self.horizon)

    @property
    def Q(self) -> np.ndarray:
        """Diagonal of Q on x = [qd, q], shape (2 nq,)."""
        return np.r_[self.q_weight_velocity, self.q_weight_position].astype(float)

    @property
    def R(self) -> np.ndarray:
        """Diagonal of R, shape (nq,)."""
        return np.asarray(self.r_weight, dtype=float)


@dataclass(frozen=True)
class EKFSettings:
    """Settings of the external-force EKF (state [q, qd, F_ee] or [q, qd, F_ee, M_ee],
    observation [q, qd]). The defaults are the paper's (Appendix B): a force only.

    Attributes:
        q_position, q_velocity, q_force: diagonal process noise per step for q [rad²],
            qd [(rad/s)²], F [N²].
        r_measurement: measurement noise of q and qd.
        p0_state, p0_force: initial covariance of (q, qd) and of F.
        wrench: also estimate a moment ``M_ee`` [N·m] at the EE origin (a full wrench), which
            an offset payload's weight exerts and a force alone cannot represent.
        q_torque, p0_torque: process noise per step and initial covariance of ``M_ee``
            [(N·m)²] (used with ``wrench``).
    """

    q_position: float = bounded(1.0, gt=0.0, le=1e12)
    q_velocity: float = bounded(0.1, gt=0.0, le=1e12)
    q_force: float = bounded(100.0, gt=0.0, le=1e12)
    r_measurement: float = bounded(0.01, gt=0.0, le=1e12)
    p0_state: float = bounded(0.01, gt=0.0, le=1e12)
    p0_force: float = bounded(100.0, gt=0.0, le=1e12)
    wrench: bool = False
    q_torque: float = bounded(10.0, gt=0.0, le=1e12)
    p0_torque: float = bounded(10.0, gt=0.0, le=1e12)

    def __post_init__(self) -> None:
        check_fields(self)
        _positive(
            "EKF noise",
            (
                self.q_position,
                self.q_velocity,
                self.q_force,
                self.r_measurement,
                self.p0_state,
                self.p0_force,
                self.q_torque,
                self.p0_torque,
            ),
        )


TUNED_EKF = EKFSettings(
    wrench=True, q_force=10.0, q_torque=1.0, q_velocity=1e-3, r_measurement=1e-4
)
"""The ``ekf`` baseline's settings: the wrench filter with the noise levels that
``bench/tune_ekf.py`` picked on 24 training episodes of the realistic world's dataset (the
README's baselines section gives the grid and the scores); never tuned on evaluation seeds."""
