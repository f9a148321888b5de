"""Inverse kinematics of the end-effector pose (damped least squares on Pinocchio).

Each solve iterates ``dq = J^T (J J^T + λ² I)^-1 e`` on the 6-D error ``e`` (position [m],
orientation log-map [rad]) from a warm start, so that a path solved point by point stays on
one branch of the redundant arm's solutions; a small null-space pull towards ``q_rest``
keeps the elbow posture from drifting.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel


def solve_ik(
    nominal: NominalModel,
    position: np.ndarray,
    rotation: np.ndarray,
    q_init: np.ndarray,
    *,
    q_rest: np.ndarray | None = None,
    damping: float = 1e-3,
    tol: float = 1e-8,
    accept: float = 1e-5,
    max_iter: int = 100,
    nullspace_gain: float = 0.05,
    orientation: bool = True,
) -> np.ndarray:
    """Joint configuration placing the EE at ``(position [m], rotation)``; raises if unreachable.

    With ``orientation=False`` only the position is solved (3 of 7 DOF), the null-space pull
    keeping the rest of the posture — e.g. joint 7, which does not move the flange origin.
    """
    q = np.array(q_init, dtype=float)
    q_rest = q if q_rest is None else q_rest
    target = pin.SE3(rotation, position)
    lo, hi = nominal.spec.q_lower, nominal.spec.q_upper
    for _ in range(max_iter):
        pose = nominal.ee_pose(q)
        current = pin.SE3(pose.rotation, pose.position)
        # Error in the world-aligned EE frame, matching LOCAL_WORLD_ALIGNED Jacobians.
        err = np.concatenate(
            [
                target.translation - current.translation,
                current.rotation @ pin.log3(current.rotation.T @ target.rotation),
            ]
        )
        J = nominal.ee_jacobian(q)
        if not orientation:
            err, J = err[:3], J[:3]
        if np.linalg.norm(err) < tol:
            return q
        JJt = J @ J.T + damping**2 * np.eye(J.shape[0])
        dq = J.T @ np.linalg.solve(JJt, err)
        N = np.eye(nominal.nq) - J.T @ np.linalg.solve(JJt, J)
        dq += N @ (nullspace_gain * (q_rest - q))
        q = np.clip(q + dq, lo, hi)
    # The null-space pull can keep the error just above a tight tol; accept small residuals.
    if np.linalg.norm(err) < accept:
        return q
    raise ConfigError(
        f"inverse kinematics did not converge to {np.round(position, 3)} (residual "
        f"{np.linalg.norm(err):.2e}); the target is probably out of reach"
    )


def solve_ik_path(
    nominal: NominalModel,
    positions: np.ndarray,
    rotation: np.ndarray,
    q_init: np.ndarray,
    *,
    orientation: bool = True,
) -> np.ndarray:
    """IK along a sampled path (T, 3), warm-started point to point (see :func:`solve_ik`)."""
    out = np.empty((positions.shape[0], nominal.nq))
    q = np.asarray(q_init, dtype=float)
    for i, p in enumerate(positions):
        q = solve_ik(nominal, p, rotation, q, q_rest=q_init, orientation=orientation)
        out[i] = q
    return out
