"""Shared helpers of the control tests: a reference plant and reference trajectories.

The plant is the Pinocchio model itself (ABA) integrated with RK4 at 1 ms under a
zero-order hold of the 50 Hz torque, optionally with a constant EE force ``F`` (world
frame) acting through ``J^T F``. (The MuJoCo world lives in ``cadelac.sim``.)
"""

from __future__ import annotations

import numpy as np

from cadelac.robot.nominal import NominalModel


def plant_step(
    model: NominalModel,
    q: np.ndarray,
    qd: np.ndarray,
    tau: np.ndarray,
    dt: float = 0.02,
    h: float = 1e-3,
    force: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate ``H qdd + C qd + g = tau + J^T F`` over ``dt`` with RK4 steps of ``h``."""

    def f(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        t = tau if force is None else tau + model.ee_jacobian(q)[:3].T @ force
        return model.aba(q, qd, t)

    for _ in range(round(dt / h)):
        k1q, k1v = qd, f(q, qd)
        k2q, k2v = qd + h / 2 * k1v, f(q + h / 2 * k1q, qd + h / 2 * k1v)
        k3q, k3v = qd + h / 2 * k2v, f(q + h / 2 * k2q, qd + h / 2 * k2v)
        k4q, k4v = qd + h * k3v, f(q + h * k3q, qd + h * k3v)
        q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q, qd


def sine_reference(
    q0: np.ndarray, t: np.ndarray, amplitude: np.ndarray, period: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """``q_ref = q0 + a (1 - cos(w t))`` (starts at rest at q0) and its derivative."""
    w = 2 * np.pi / period
    tt = t[:, None]
    return q0 + amplitude * (1 - np.cos(w * tt)), amplitude * w * np.sin(w * tt)
