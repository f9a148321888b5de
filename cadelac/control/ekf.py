"""EKF estimating a constant end-effector force or wrench (the paper's Sec. IV-C baseline).

State ``x_a = [q, qd, W_ee]`` (2 nq + n_w), observation ``y_a = [q, qd]``, with the model

    H(q) qdd + C(q, qd) qd + g(q) = tau + J_ee(q)ᵀ W_ee,     Ẇ_ee = 0

In the paper's form ``W_ee = F_ee`` [N] is a force at the EE frame origin, world-aligned
(``J_ee`` = linear rows of the LOCAL_WORLD_ALIGNED frame Jacobian, n_w = 3). With
``EKFSettings.wrench`` it is the full wrench ``[F_ee, M_ee]`` ([N], [N·m]; all six rows of
that Jacobian, n_w = 6): an offset payload's weight ``m g`` at ``c`` also exerts the moment
``c x m g`` about the EE origin, which no force there can represent (and which alone drives
joint 7). The transition over one control period is the
MPC's own RK4 interval (same discretisation, 50 Hz) with ``tau_ext = J(q_k)ᵀ F`` held over
the interval, so its Jacobian comes for free from the interval's sensitivities ``A, B``:

    ∂(q⁺, qd⁺)/∂q  = A_q + B ∂(Jᵀ W)/∂q,   ∂/∂qd = A_qd,   ∂/∂W = B Jᵀ,   ∂W⁺/∂W = I

(``∂(Jᵀ W)/∂q`` by central differences of the Jacobian, 14 kinematics calls). The filter
arithmetic (gain, covariance update) is filterpy's ``ExtendedKalmanFilter``. Noise
defaults: Q = diag(1_7, 0.1·1_7, 100·1_3), R = 0.01·1_14 (paper, Appendix B).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from cadelac.control.arm_ode import ParameterLayout
from cadelac.control.settings import EKFSettings
from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel

#: ``(x = [qd, q], u [N·m], p) -> (x_next, A, B)`` of one control interval.
IntervalFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple]


class ForceEstimate(NamedTuple):
    force: np.ndarray  # F_ee (3,) [N], world-aligned, at the EE origin
    tau_ext: np.ndarray  # J_ee(q)ᵀ W_ee (nq,) [N·m]
    covariance: np.ndarray  # (n_w, n_w) posterior covariance of W_ee [N², N·m·N, (N·m)²]
    moment: np.ndarray  # M_ee (3,) [N·m], world-aligned; zeros without ``wrench``


class ExternalForceEKF:
    """Extended Kalman filter on ``[q, qd, F_ee]`` driven at the control rate."""

    def __init__(
        self,
        nominal: NominalModel,
        interval: IntervalFunction,
        layout: ParameterLayout,
        settings: EKFSettings | None = None,
        fd_step: float = 1e-6,
    ) -> None:
        self.nominal = nominal
        self.interval = interval
        self.layout = layout
        self.settings = s = settings or EKFSettings()
        self.nq = nq = nominal.nq
        self.nw = 6 if s.wrench else 3
        self.n = 2 * nq + self.nw
        self.fd_step = fd_step
        self.kf = ExtendedKalmanFilter(dim_x=self.n, dim_z=2 * nq)
        wrench_q = [s.q_force] * 3 + ([s.q_torque] * 3 if s.wrench else [])
        self.kf.Q = np.diag(np.r_[np.full(nq, s.q_position), np.full(nq, s.q_velocity), wrench_q])
        self.kf.R = s.r_measurement * np.eye(2 * nq)
        self._H = np.hstack([np.eye(2 * nq), np.zeros((2 * nq, self.nw))])
        self._initialised = False

    def reset(self, q: np.ndarray, qd: np.ndarray, force: np.ndarray | None = None) -> None:
        """Start from the measurement with ``W = force`` (default 0; n_w entries) and the prior
        covariance."""
        s = self.settings
        nw = self.nw
        f0 = np.zeros(nw) if force is None else np.asarray(force, dtype=float).reshape(nw)
        self.kf.x = np.r_[q, qd, f0].astype(float)
        p0_wrench = [s.p0_force] * 3 + ([s.p0_torque] * 3 if s.wrench else [])
        self.kf.P = np.diag(np.r_[np.full(2 * self.nq, s.p0_state), p0_wrench])
        self._initialised = True

    def jacobian_ee(self, q: np.ndarray) -> np.ndarray:
        """Rows of the world-aligned EE Jacobian the wrench acts through, (n_w, nq): the linear
        ones [m/rad], then with ``wrench`` the angular ones [1/rad]."""
        return self.nominal.ee_jacobian(q)[: self.nw]

    def transition(self, x: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x_a⁺ = f(x_a, tau)`` and ``∂f/∂x_a`` (n, n) over one control interval."""
        nq = self.nq
        q, qd, F = x[:nq], x[nq : 2 * nq], x[2 * nq :]
        J = self.jacobian_ee(q)
        p = self.layout.pack(tau_ext=J.T @ F)
        xn, A, B = self.interval(np.r_[qd, q], tau, p)
        xn, A, B = np.asarray(xn).ravel(), np.asarray(A), np.asarray(B)
        dtau_dq = np.empty((nq, nq))
        h = self.fd_step
        for j in range(nq):
            e = np.zeros(nq)
            e[j] = h
            dtau_dq[:, j] = (self.jacobian_ee(q + e).T @ F - self.jacobian_ee(q - e).T @ F) / (
                2 * h
            )
        # Rows of the interval map are [qd⁺, q⁺]; reorder to [q⁺, qd⁺].
        perm = np.r_[np.arange(nq, 2 * nq), np.arange(nq)]
        A, B, xn = A[perm], B[perm], xn[perm]
        Fx = np.zeros((self.n, self.n))
        Fx[: 2 * nq, :nq] = A[:, nq:] + B @ dtau_dq
        Fx[: 2 * nq, nq : 2 * nq] = A[:, :nq]
        Fx[: 2 * nq, 2 * nq :] = B @ J.T
        Fx[2 * nq :, 2 * nq :] = np.eye(self.nw)
        return np.r_[xn, F], Fx

    def update(
        self, q: np.ndarray, qd: np.ndarray, tau_applied: np.ndarray | None
    ) -> ForceEstimate:
        """Predict over the last interval (torque ``tau_applied`` held), then correct with the
        new measurement ``(q, qd)``. ``tau_applied=None`` (first step) only corrects.

        Raises:
            ConfigError: on non-finite inputs.
        """
        z = np.r_[q, qd].astype(float)
        if z.shape != (2 * self.nq,) or not np.isfinite(z).all():
            raise ConfigError("EKF measurement must be finite [q, qd]")
        if not self._initialised:
            self.reset(q, qd)
        if tau_applied is not None:
            tau = np.asarray(tau_applied, dtype=float).reshape(self.nq)
            x_pred, Fx = self.transition(self.kf.x, tau)
            if np.isfinite(x_pred).all() and np.isfinite(Fx).all():
                self.kf.F = Fx
                self.kf.x = x_pred
                self.kf.P = Fx @ self.kf.P @ Fx.T + self.kf.Q
            else:  # keep the force, restart the joint state from the measurement
                self.kf.x[: 2 * self.nq] = z
        H = self._H
        self.kf.update(z, lambda _x: H, lambda x: H @ x)
        W = self.kf.x[2 * self.nq :].copy()
        return ForceEstimate(
            W[:3].copy(),
            self.jacobian_ee(q).T @ W,
            self.kf.P[2 * self.nq :, 2 * self.nq :].copy(),
            W[3:].copy() if self.nw == 6 else np.zeros(3),
        )
