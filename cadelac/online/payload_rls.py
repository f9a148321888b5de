"""Online payload identification: recursive least squares on the payload's inertial parameters.

The classical adaptive baseline to CaDeLaC (issue 15): what a roboticist would reach for
instead of a learned model. A payload rigidly held by the hand only changes the inertial
parameters of the last link, and rigid-body dynamics are linear in them:

    tau_res = tau - RNEA_nom(q, qd, qdd) = Y_n(q, qd, qdd) pi + D qd + F tanh(qd/v_s) + e  [N·m]

``Y_n`` (nq × 10) is the last joint's block of Pinocchio's joint-torque regressor
(``pin.computeJointTorqueRegressor``) mapped into the hand (end-effector) frame, ``Y_n T``
with ``T`` the linear map of a body's parameters from the hand frame to the joint frame
(``SE3.act`` on an inertia is linear in them), so that ``pi = (m, m c, I)`` are the payload's
dynamic parameters *in the hand frame*, in Pinocchio's order ``[m, h_x, h_y, h_z, I_xx, I_xy,
I_yy, I_xz, I_yz, I_zz]``, ``h = m c`` [kg·m], ``I`` [kg·m²] about the hand frame's origin.
The prior mean (no payload) then pulls a CoM that the motion cannot reveal towards the hand,
where a grasped object is, rather than towards the wrist joint. ``D``, ``F``
(diagonal, optional) are viscous [N·m·s/rad] and Coulomb [N·m] friction per joint: the nominal
model has none, so without them friction would be read as payload (nuisance parameters). The
Coulomb column is ``tanh(qd / v_s)`` rather than ``sign(qd)``: near rest the measured velocity's
sign is the sensor noise's, which would feed the estimate noise (``v_s`` = ``coulomb_width``).

Exponentially weighted least squares with forgetting ``lambda`` (per sample) on
``theta = [pi, diag D, diag F]`` and a Gaussian prior ``N(0, P0)`` (no payload, no friction)
that is **not** forgotten, kept in information form:

    A_k = lambda A_{k-1} + (1 - lambda) P0⁻¹ + Phi_kᵀ Phi_k / sigma²
    b_k = lambda b_{k-1} + Phi_kᵀ y_k / sigma²,         theta_k = A_k⁻¹ b_k

``sigma`` [N·m] is the measurement noise assumed. Forgetting lets the estimate follow a payload
change with time constant ``dt / (1 - lambda)``. Classical covariance-form RLS forgets the
prior too, so directions the motion does not excite wind up without bound and wander: in
pick-and-place the hand points down throughout, so the CoM's offset along gravity is seen by
no gravity torque, and the estimate drifted to the CoM bound. Here ``A >= P0⁻¹`` always: an
unexcited direction relaxes to the prior instead. A payload change (pick or drop) shows as a
jump of the prediction error: when the normalised innovation ``||y - Phi theta|| / (sigma
sqrt(nq))`` stays above ``reset_threshold`` for ``reset_samples`` samples, the data's
information is dropped (``A = P0⁻¹``, ``b = P0⁻¹ theta``: the estimate is kept as the start), so
the estimate re-adapts at once instead of at the forgetting rate.

**Physical consistency.** The raw least-squares ``pi`` need not be a body. A payload is
realisable exactly when its pseudo-inertia

    J(pi) = [[Sigma, h], [hᵀ, m]],   Sigma = tr(I)/2 · 1 - I                  (Wensing et al. 2017)

is positive semidefinite. :meth:`PayloadRLS.estimate` returns the Frobenius-nearest consistent
parameters (eigenvalues of ``J`` clipped at 0), never the raw ones: ``m >= 0``, the rotational
inertia about the centre of mass positive semidefinite and satisfying the triangle
inequalities. The internal state keeps the raw ``theta`` (projection inside the recursion
would bias it).

The MPC's payload model is a point mass at the hand (``Payload(mass, com)``, the oracle's
model). :meth:`PayloadEstimate.point_mass` gives it from the estimate: ``m`` and ``c = h / m``;
the rotational inertia about the CoM is estimated and reported but not passed on (exact for
the point-mass payloads of the simulated scenarios).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import scipy.linalg

from cadelac.config import bounded, check_fields
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import Payload
from cadelac.robot.residual import residual_sample

N_INERTIAL = 10
"""Dynamic parameters of one rigid body: m, m c (3), I (6)."""

#: Prior standard deviation of each parameter (the diagonal of P0's square root): a
#: payload of up to 4 kg within 0.3 m of the hand (|h| <= 1.2 kg·m, |I| <= ~0.5 kg·m²), and
#: the friction of a Franka joint (D ~ 0.2 N·m·s/rad, F ~ 1 N·m).
_PRIOR_STD = {"mass": 4.0, "first": 1.2, "inertia": 0.5, "viscous": 0.5, "coulomb": 2.0}


@dataclass(frozen=True)
class RLSConfig:
    """Settings of :class:`PayloadRLS`.

    Attributes:
        forgetting: lambda per sample, in (0, 1]; 1 = no forgetting. At 50 Hz 0.995 forgets
            with a time constant of 4 s.
        noise_std: measurement noise sigma of the residual torque [N·m] the gain assumes.
        prior_scale: multiplies the prior's standard deviations (the prior is N(0, P0)).
        coulomb_width: velocity scale v_s of the smooth Coulomb column tanh(qd / v_s)
            [rad/s].
        friction: also estimate viscous and Coulomb friction per joint.
        reset_threshold: normalised innovation [-] above which a sample counts as a jump;
            0 disables the reset.
        reset_samples: consecutive jump samples that reset the covariance.
        min_mass: below this estimated mass [kg] the point-mass CoM is set to the hand
            origin (``h / m`` is meaningless for a vanishing mass).
        max_com: bound on the point mass's CoM distance from the hand [m].
    """

    forgetting: float = bounded(0.995, gt=0.0, le=1.0)
    noise_std: float = bounded(1.0, gt=0.0, le=1e3)
    prior_scale: float = bounded(1.0, gt=0.0, le=1e6)
    coulomb_width: float = bounded(0.05, gt=0.0, le=10.0)
    friction: bool = True
    reset_threshold: float = bounded(4.0, ge=0.0, le=1e6)
    reset_samples: int = bounded(3, ge=1, le=10_000)
    min_mass: float = bounded(0.05, ge=0.0, le=100.0)
    max_com: float = bounded(0.5, gt=0.0, le=10.0)

    def __post_init__(self) -> None:
        check_fields(self)


def point_mass_parameters(payload: Payload) -> np.ndarray:
    """Dynamic parameters (10,) of a point-mass payload in the hand frame: ``m``, ``m c`` and
    ``I = m (|c|² 1 - c cᵀ)`` about the hand origin."""
    c = payload.com_array
    return np.asarray(pin.Inertia(payload.mass, c, np.zeros((3, 3))).toDynamicParameters())


def pseudo_inertia(pi: np.ndarray) -> np.ndarray:
    """``J(pi)`` (4, 4) of dynamic parameters ``pi`` (10,) in Pinocchio's order."""
    m, h = pi[0], pi[1:4]
    xx, xy, yy, xz, yz, zz = pi[4:10]
    inertia = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    J = np.empty((4, 4))
    J[:3, :3] = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    J[:3, 3] = J[3, :3] = h
    J[3, 3] = m
    return J


def from_pseudo_inertia(J: np.ndarray) -> np.ndarray:
    """The dynamic parameters (10,) of a pseudo-inertia ``J`` (inverse of
    :func:`pseudo_inertia`: ``I = tr(Sigma) 1 - Sigma``)."""
    sigma = 0.5 * (J[:3, :3] + J[:3, :3].T)
    inertia = np.trace(sigma) * np.eye(3) - sigma
    h = 0.5 * (J[:3, 3] + J[3, :3])
    return np.array(
        [
            J[3, 3],
            *h,
            inertia[0, 0],
            inertia[0, 1],
            inertia[1, 1],
            inertia[0, 2],
            inertia[1, 2],
            inertia[2, 2],
        ]
    )


def is_consistent(pi: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether ``pi`` is a physically realisable body (``J(pi)`` PSD up to ``tol``)."""
    return bool(np.linalg.eigvalsh(pseudo_inertia(pi)).min() >= -tol)


def project_consistent(pi: np.ndarray) -> np.ndarray:
    """The Frobenius-nearest consistent parameters: ``J(pi)``'s negative eigenvalues set to 0."""
    w, V = np.linalg.eigh(pseudo_inertia(pi))
    return from_pseudo_inertia((V * np.clip(w, 0.0, None)) @ V.T)


@dataclass(frozen=True)
class PayloadEstimate:
    """A consistent payload estimate in the hand (end-effector) frame.

    Attributes:
        pi: dynamic parameters (10,), physically consistent.
        friction: viscous then Coulomb coefficients (2 nq,), or empty.
        raw_consistent: whether the unprojected least-squares estimate was consistent.
    """

    pi: np.ndarray
    friction: np.ndarray
    raw_consistent: bool

    @property
    def mass(self) -> float:
        return float(self.pi[0])

    def point_mass(self, min_mass: float, max_com: float) -> Payload:
        """The MPC's payload model: mass ``m`` at ``c = h / m`` [m] in the hand frame; CoM at
        the hand origin below ``min_mass`` [kg] and clipped to ``max_com`` [m] from it."""
        m = max(self.mass, 0.0)
        if m < max(min_mass, 1e-12):
            return Payload(m, (0.0, 0.0, 0.0))
        c = self.pi[1:4] / m
        dist = float(np.linalg.norm(c))
        if dist > max_com:
            c = c * (max_com / dist)
        return Payload(m, (float(c[0]), float(c[1]), float(c[2])))


def hand_to_joint_map(placement: pin.SE3) -> np.ndarray:
    """``T`` (10, 10): a body's dynamic parameters in the joint frame from those in the hand
    frame placed at ``placement`` (hand in joint). ``SE3.act`` on an inertia is linear in the
    parameters; its columns are taken as differences about a unit body, because Pinocchio
    cannot build an inertia of zero mass from parameters."""
    base_pi = pin.Inertia(1.0, np.zeros(3), np.eye(3)).toDynamicParameters()
    base = placement.act(pin.Inertia.FromDynamicParameters(base_pi)).toDynamicParameters()
    cols = [
        placement.act(pin.Inertia.FromDynamicParameters(base_pi + e)).toDynamicParameters() - base
        for e in np.eye(N_INERTIAL)
    ]
    return np.column_stack(cols)


class PayloadRLS:
    """Recursive least squares on ``[pi, D, F]`` (see the module docstring).

    Args:
        nominal: the unloaded nominal model (with its rotor inertia): the residual's reference.
        config: RLS settings.
    """

    def __init__(self, nominal: NominalModel, config: RLSConfig | None = None) -> None:
        if not nominal.payload.is_empty:
            raise ValueError("PayloadRLS needs the unloaded nominal model")
        self.nominal = nominal
        self.config = config or RLSConfig()
        self.nq = nominal.nq
        model = nominal.model
        self._data = model.createData()
        frame = model.frames[nominal.ee_frame_id]
        self.joint = int(frame.parentJoint)
        self._hand_to_joint = hand_to_joint_map(frame.placement)
        self._cols = slice(N_INERTIAL * (self.joint - 1), N_INERTIAL * self.joint)
        std = [_PRIOR_STD["mass"]] + [_PRIOR_STD["first"]] * 3 + [_PRIOR_STD["inertia"]] * 6
        if self.config.friction:
            std += [_PRIOR_STD["viscous"]] * self.nq + [_PRIOR_STD["coulomb"]] * self.nq
        self.P0 = np.diag(np.square(np.asarray(std) * self.config.prior_scale))
        self._A0 = np.linalg.inv(self.P0)
        self.n_params = len(std)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget everything: no payload, no friction, the prior."""
        self.theta = np.zeros(self.n_params)
        self._A = self._A0.copy()
        self._b = np.zeros(self.n_params)
        self._jumps = 0
        self.resets = 0
        self.samples = 0
        self._prev = None

    @property
    def P(self) -> np.ndarray:
        """The posterior covariance ``A⁻¹`` of ``theta`` (n_params, n_params)."""
        return np.linalg.inv(self._A)

    # --- the regression ---------------------------------------------------------------------
    def regressor(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """``Phi`` (nq, n_params): the payload's regressor block, then the friction columns."""
        Y = pin.computeJointTorqueRegressor(self.nominal.model, self._data, q, qd, qdd)
        blocks = [np.asarray(Y)[:, self._cols] @ self._hand_to_joint]
        if self.config.friction:
            blocks += [np.diag(qd), np.diag(np.tanh(qd / self.config.coulomb_width))]
        return np.hstack(blocks)

    def update(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau_res: np.ndarray) -> None:
        """One RLS step on the sample ``tau_res`` [N·m] at ``(q, qd, qdd)``; a non-finite
        sample is skipped (it would poison ``P`` for good)."""
        if not (
            np.all(np.isfinite(q))
            and np.all(np.isfinite(qd))
            and np.all(np.isfinite(qdd))
            and np.all(np.isfinite(tau_res))
        ):
            return
        cfg = self.config
        Phi = self.regressor(q, qd, qdd)
        innovation = tau_res - Phi @ self.theta
        lam, w = cfg.forgetting, 1.0 / cfg.noise_std**2
        A = lam * self._A + (1.0 - lam) * self._A0 + w * (Phi.T @ Phi)
        b = lam * self._b + w * (Phi.T @ tau_res)
        self._A, self._b = 0.5 * (A + A.T), b
        # A >= P0⁻¹ > 0, so the Cholesky solve never fails.
        self.theta = scipy.linalg.cho_solve(scipy.linalg.cho_factor(self._A), self._b)
        self.samples += 1
        if cfg.reset_threshold > 0.0:
            score = float(np.linalg.norm(innovation)) / (cfg.noise_std * np.sqrt(self.nq))
            self._jumps = self._jumps + 1 if score > cfg.reset_threshold else 0
            if self._jumps >= cfg.reset_samples:
                self._A = self._A0.copy()
                self._b = self._A0 @ self.theta
                self._jumps = 0
                self.resets += 1

    def observe(
        self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None, dt: float
    ) -> None:
        """Online use at control step k: with the new measurement ``(q_k, qd_k)`` the previous
        sample's acceleration ``(qd_k - qd_{k-1}) / dt`` and residual are known (the torque
        ``tau_prev`` [N·m] applied over the last period), so that sample updates the estimate,
        exactly as the CaDeLaC encoder's history is built (:mod:`cadelac.online.context`)."""
        if self._prev is not None and tau_prev is not None:
            q0, qd0 = self._prev
            res = residual_sample(self.nominal, q0, qd0, qd, tau_prev, dt)
            self.update(q0, qd0, (qd - qd0) / dt, res)
        self._prev = (np.array(q, dtype=float), np.array(qd, dtype=float))

    def payload_torque(
        self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, pi: np.ndarray
    ) -> np.ndarray:
        """``Y_n T pi`` (nq,) [N·m]: the torque a payload of parameters ``pi`` (hand frame) adds
        at ``(q, qd, qdd)``, i.e. ``RNEA_loaded - RNEA_nominal`` without building the loaded
        model."""
        return self.regressor(q, qd, qdd)[:, :N_INERTIAL] @ pi

    # --- the estimate -----------------------------------------------------------------------
    @property
    def raw_pi(self) -> np.ndarray:
        """The unprojected least-squares payload parameters (10,)."""
        return self.theta[:N_INERTIAL].copy()

    def estimate(self) -> PayloadEstimate:
        """The current estimate, projected onto physically consistent parameters."""
        raw = self.raw_pi
        consistent = is_consistent(raw)
        pi = raw if consistent else project_consistent(raw)
        return PayloadEstimate(pi, self.theta[N_INERTIAL:].copy(), consistent)

    def payload(self) -> Payload:
        """The estimate as the MPC's point-mass payload model."""
        cfg = self.config
        return self.estimate().point_mass(cfg.min_mass, cfg.max_com)
