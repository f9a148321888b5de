"""Nominal rigid-body model of an arm (Pinocchio): ``H(q) qdd + C(q, qd) qd + g(q) = tau``.

All quantities are in SI units: q [rad], qd [rad/s], qdd [rad/s²], tau [N·m].
Batched helpers take arrays of shape (B, nq) and loop in C++ calls (~µs each).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec


class EEPose(NamedTuple):
    position: np.ndarray  # (3,) [m], world frame
    rotation: np.ndarray  # (3, 3), world <- ee


class Derivatives(NamedTuple):
    """Partial derivatives of a dynamics map with respect to (q, qd, third argument)."""

    d_dq: np.ndarray  # (nq, nq)
    d_dqd: np.ndarray  # (nq, nq)
    d_du: np.ndarray  # (nq, nq): d tau/d qdd = H for RNEA, d qdd/d tau = H^-1 for ABA


def build_pinocchio_model(spec: RobotSpec) -> pin.Model:
    """The arm's Pinocchio model with every non-actuated joint locked at zero."""
    full = pin.buildModelFromUrdf(str(spec.urdf_path))
    lock = [full.getJointId(n) for n in spec.locked_joints if full.existJointName(n)]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    names = tuple(model.names[1:])
    if names != spec.joint_names:
        raise ValueError(
            f"{spec.name}: URDF joints {names} do not match the spec {spec.joint_names}"
        )
    return model


class NominalModel:
    """Rigid-body dynamics of ``spec`` (optionally with a point-mass payload at the EE).

    With ``armature=True`` the joints' known rotor inertia (``spec.joint_dynamics.armature``
    [kg·m²]) is Pinocchio's ``model.armature``, so RNEA, CRBA and ABA all use
    ``H(q) + diag(a)``; friction is never part of it (that is for the residual to learn).
    """

    def __init__(
        self, spec: RobotSpec, payload: Payload = NO_PAYLOAD, *, armature: bool = False
    ) -> None:
        self.spec = spec
        self.payload = payload
        self.has_armature = armature
        model = build_pinocchio_model(spec)
        if armature:
            model.armature = np.asarray(spec.joint_dynamics.armature, dtype=float)
        if not model.existFrame(spec.ee_frame):
            raise ValueError(f"{spec.name}: no frame {spec.ee_frame!r} in the URDF")
        self.ee_frame_id = model.getFrameId(spec.ee_frame)
        if not payload.is_empty:
            frame = model.frames[self.ee_frame_id]
            # Point mass expressed in the parent joint frame: c_joint = placement * c_ee.
            c_joint = frame.placement.act(payload.com_array)
            model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + pin.Inertia(
                payload.mass, c_joint, np.zeros((3, 3))
            )
        self.model = model
        self.data = model.createData()
        self.nq = model.nq

    @classmethod
    def for_world(cls, spec: RobotSpec, world: str, payload: Payload = NO_PAYLOAD) -> NominalModel:
        """The model a user has of the arm in ``world``: with the rotor inertia in the
        ``"realistic"`` world (where the simulated joints carry it), without in ``"ideal"``."""
        return cls(spec, payload, armature=world == "realistic")

    def with_payload(self, payload: Payload) -> NominalModel:
        """The same arm with ``payload`` appended to the last link (the 'oracle' model)."""
        return NominalModel(self.spec, payload, armature=self.has_armature)

    # --- single-state dynamics -------------------------------------------------------------
    def rnea(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Inverse dynamics ``tau = H qdd + C qd + g`` [N·m], shape (nq,)."""
        return pin.rnea(self.model, self.data, q, qd, qdd).copy()

    def aba(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Forward dynamics ``qdd = H^-1 (tau - C qd - g)`` [rad/s²], shape (nq,)."""
        return pin.aba(self.model, self.data, q, qd, tau).copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia ``H(q)`` [kg·m²], symmetric (nq, nq)."""
        H = pin.crba(self.model, self.data, q)
        # crba fills the upper triangle only.
        return np.triu(H) + np.triu(H, 1).T

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``C(q, qd)`` [N·m·s] with ``dH/dt - 2C`` skew-symmetric (Christoffel form)."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, qd).copy()

    def nonlinear_effects(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``C(q, qd) qd + g(q)`` [N·m]."""
        return pin.nonLinearEffects(self.model, self.data, q, qd).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``g(q) = dV/dq`` [N·m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        return float(pin.computeKineticEnergy(self.model, self.data, q, qd))

    def potential_energy(self, q: np.ndarray) -> float:
        return float(pin.computePotentialEnergy(self.model, self.data, q))

    # --- derivatives ------------------------------------------------------------------------
    def rnea_derivatives(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> Derivatives:
        """Analytic ``d tau / d(q, qd, qdd)``."""
        dq, dv, H = pin.computeRNEADerivatives(self.model, self.data, q, qd, qdd)
        H = np.triu(H) + np.triu(H, 1).T
        return Derivatives(dq.copy(), dv.copy(), H)

    def aba_derivatives(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> Derivatives:
        """Analytic ``d qdd / d(q, qd, tau)``."""
        dq, dv, Minv = pin.computeABADerivatives(self.model, self.data, q, qd, tau)
        Minv = np.triu(Minv) + np.triu(Minv, 1).T
        return Derivatives(dq.copy(), dv.copy(), Minv)

    # --- kinematics -------------------------------------------------------------------------
    def ee_pose(self, q: np.ndarray) -> EEPose:
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf[self.ee_frame_id]
        return EEPose(oMf.translation.copy(), oMf.rotation.copy())

    def ee_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric EE Jacobian (6, nq), linear rows first, world-aligned at the EE origin."""
        return pin.computeFrameJacobian(
            self.model, self.data, q, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
        ).copy()

    def self_motion_batch(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The arm's self-motion direction and its nominal inertia at (B, nq) configurations.

        ``n`` (B, nq) is the unit vector spanning the null space of the EE Jacobian (joint
        motion that leaves the flange still; the smallest right-singular vector, sign
        fixed by ``n_0 >= 0``), ``h_n = nᵀ H(q) n`` (B,) [kg·m²]. A rigid payload adds no
        inertia along ``n`` (its inertia is ``Jᵀ Λ J``), while ``h_n`` is small where joints
        1 and 3 are coaxial (q2 = 0). For an arm without redundancy (nq <= 6) ``n`` is zero.
        """
        q = np.asarray(q, dtype=float)
        n_out = np.zeros_like(q)
        h_out = np.zeros(q.shape[0])
        if self.nq <= 6:
            return n_out, h_out
        for i in range(q.shape[0]):
            J = self.ee_jacobian(q[i])
            n = np.linalg.svd(J)[2][-1]
            n = n if n[0] >= 0 else -n
            n_out[i] = n
            h_out[i] = n @ self.mass_matrix(q[i]) @ n
        return n_out, h_out

    # --- batched helpers --------------------------------------------------------------------
    def rnea_batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Inverse dynamics for (B, nq) arrays, returns (B, nq) [N·m]."""
        out = np.empty_like(np.asarray(q, dtype=float))
        for i in range(out.shape[0]):
            out[i] = pin.rnea(self.model, self.data, q[i], qd[i], qdd[i])
        return out

    def mass_matrix_batch(self, q: np.ndarray) -> np.ndarray:
        """:meth:`mass_matrix` at (B, nq) configurations, (B, nq, nq) [kg·m²]."""
        q = np.asarray(q, dtype=float)
        out = np.empty((q.shape[0], self.nq, self.nq))
        for i in range(q.shape[0]):
            out[i] = self.mass_matrix(q[i])
        return out

    def gravity_batch(self, q: np.ndarray) -> np.ndarray:
        out = np.empty_like(np.asarray(q, dtype=float))
        for i in range(out.shape[0]):
            out[i] = pin.computeGeneralizedGravity(self.model, self.data, q[i])
        return out

    def ee_position_batch(self, q: np.ndarray) -> np.ndarray:
        """EE positions (B, 3) [m] for configurations (B, nq)."""
        out = np.empty((q.shape[0], 3))
        for i in range(q.shape[0]):
            pin.framesForwardKinematics(self.model, self.data, q[i])
            out[i] = self.data.oMf[self.ee_frame_id].translation
        return out
