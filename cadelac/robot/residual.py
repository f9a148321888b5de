"""Measured residual torque along a sampled trajectory.

With samples ``k`` at period ``dt`` holding ``(q_k, qd_k)`` and the torque ``tau_k`` held on
``[t_k, t_k + dt)``, the acceleration seen by a learner is the forward difference of the
measured velocity ``qdd_k = (qd_{k+1} - qd_k) / dt`` (available one sample later online), the
nominal torque ``tau_nom_k = RNEA(q_k, qd_k, qdd_k)`` and the residual ``tau_res = tau - tau_nom``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cadelac.robot.nominal import NominalModel


class ResidualSamples(NamedTuple):
    qdd: np.ndarray  # (T, nq) [rad/s²]
    tau_nom: np.ndarray  # (T, nq) [N·m]
    tau_res: np.ndarray  # (T, nq) [N·m]


def residual_samples(
    nominal: NominalModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float
) -> ResidualSamples:
    """Residuals of ``T`` samples from ``q, qd`` of shape (T + 1, nq) and ``tau`` (T, nq)."""
    qdd = np.diff(qd, axis=0) / dt
    tau_nom = nominal.rnea_batch(q[:-1], qd[:-1], qdd)
    return ResidualSamples(qdd, tau_nom, tau - tau_nom)


def residual_sample(
    nominal: NominalModel,
    q: np.ndarray,
    qd: np.ndarray,
    qd_next: np.ndarray,
    tau: np.ndarray,
    dt: float,
) -> np.ndarray:
    """The residual ``tau - RNEA(q, qd, (qd_next - qd)/dt)`` of one sample [N·m] (online use)."""
    return tau - nominal.rnea(q, qd, (qd_next - qd) / dt)
