"""The data-collection controller: LQR on the feedback-linearised nominal model.

With the computed-torque change of input ``tau = H(q) v + n(q, qd)`` (``n = C qd + g``) the
nominal arm becomes ``qdd = v``, so the tracking error ``x = [e_qd, e_q]`` (``e = q - q_ref``)
obeys the double integrator ``ex'' = v - qdd_ref``. We discretise it exactly under
zero-order hold at the control period ``dt``,

.. math::
    x_{k+1} = A x_k + B w_k,\\quad A = \\begin{bmatrix} I & 0 \\\\ dt I & I \\end{bmatrix},\\;
    B = \\begin{bmatrix} dt I \\\\ dt^2/2 I \\end{bmatrix},\\; w = v - qdd_{ref}

and solve the discrete algebraic Riccati equation once, ``R_LQR = 0.05 I_7`` weighting the
virtual acceleration ``w`` [rad/s²]. The control law is
``tau = H_d(q)(qdd_ref - K x) + n(q, qd)``, clamped to the torque limits. Because ``K`` is
constant, one step costs one RNEA (a few µs) and the nominal closed loop has the same poles
in every configuration.

The default is the paper's ``Q_LQR = 100 I_14`` on ``[e_qd, e_q]`` (tests/control/test_lqr.py
checks the resulting tracking). Its position pole sits at 1 rad/s; in the ideal world (no
rotor inertia, no friction) a payload then drifts the wrist by 1–3 rad and joint 7 spins
freely under an offset payload, so the project weighted the position error by
``100 / (0.1 s)² = 1e4`` until issue 13 (``--config deviations``; the position pole near
10 rad/s). In the realistic world the paper's weights collect without a diverged episode and
their data train models at least as good (README, "The defaults"). ``H_d``
is the nominal inertia with its diagonal floored at ``inertia_floor`` [kg·m²] (default 1.5x the
smallest diagonal entry at the home pose, 0.01 kg·m² on the Panda): the bare
joint-7 inertia (≈0.007 kg·m²) turns payload torques of several N·m into large accelerations
that a 50 Hz loop cannot reject; the floor raises its torque stiffness while keeping the
zero-order-hold loop of the unloaded arm stable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import solve_discrete_are

from cadelac.config import bounded, check_fields
from cadelac.robot.nominal import NominalModel


@dataclass(frozen=True)
class LQRConfig:
    """Weights of the data-collection LQR: the paper's ``Q = 100 I``, ``R = 0.05 I``.

    The project weighted positions by 1e4 until issue 13 (``--config deviations``), for a
    tighter tracking of the excitation in the ideal world.
    """

    velocity_weight: float = bounded(100.0, gt=0.0)  # on e_qd [(rad/s)^-2]
    position_weight: float = bounded(100.0, gt=0.0)  # on e_q [rad^-2]
    r_weight: float = bounded(0.05, gt=0.0)  # on the virtual acceleration [(rad/s²)^-2]
    # [kg·m²]; None: 1.5x the smallest inertia diagonal at the home pose (Panda: 0.01, joint
    # 7's 0.0067; FR3: 0.003, joint 7's 0.002). Above ~3x the unloaded loop goes unstable.
    inertia_floor: float | None = bounded(None, ge=0.0, le=100.0)

    def __post_init__(self) -> None:
        check_fields(self)


def lqr_gain(nq: int, dt: float, config: LQRConfig) -> np.ndarray:
    """Constant gain ``K`` (nq, 2 nq) on ``x = [e_qd, e_q]`` of the discrete double integrator."""
    eye = np.eye(nq)
    A = np.block([[eye, np.zeros((nq, nq))], [dt * eye, eye]])
    B = np.vstack([dt * eye, 0.5 * dt**2 * eye])
    Q = np.diag([config.velocity_weight] * nq + [config.position_weight] * nq)
    R = config.r_weight * eye
    P = solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


class ComputedTorqueLQR:
    """``tau = sat(H_d(q)(qdd_ref - K [qd - qd_ref, q - q_ref]) + C qd + g)``, nominal model."""

    def __init__(self, nominal: NominalModel, dt: float, config: LQRConfig | None = None) -> None:
        self.nominal = nominal
        self.config = config or LQRConfig()
        self.K = lqr_gain(nominal.nq, dt, self.config)
        self.tau_limit = nominal.spec.tau_limit.copy()
        self._neg_limit = -self.tau_limit
        self._model, self._data = nominal.model, nominal.data
        floor = self.config.inertia_floor
        if floor is None:
            floor = 1.5 * float(np.diag(nominal.mass_matrix(nominal.spec.q_home)).min())
        self.floor = floor  # [kg·m²]

    def __call__(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
    ) -> np.ndarray:
        x = np.concatenate([qd - qd_ref, q - q_ref])
        v = qdd_ref - self.K @ x
        # RNEA with qdd = v gives H v + C qd + g in one pass; the floor adds its share on top.
        tau = pin.rnea(self._model, self._data, q, qd, v)
        if self.floor > 0:
            # Only the diagonal of H is needed, and CRBA fills it; symmetrising the whole
            # matrix (NominalModel.mass_matrix) would cost more than the CRBA itself.
            H_diag = np.diag(pin.crba(self._model, self._data, q))
            tau += np.maximum(self.floor - H_diag, 0.0) * v
        # minimum/maximum == clip for these arrays, without np.clip's dispatch overhead.
        return np.minimum(np.maximum(tau, self._neg_limit), self.tau_limit)
