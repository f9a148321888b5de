"""``ekf``: EKF-MPC, the external-force EKF's torque held over the MPC's horizon.

The model is ``H qdd + C qd + g = tau + J^T F^``, so the residual it predicts is
``tau - tau_nom = -J^T F^`` [N·m] with the estimate of the last step.
"""

from __future__ import annotations

import numpy as np

from cadelac.control.controllers import ekf_mpc
from cadelac.control.ekf_controller import EKFMPCController
from cadelac.policies.base import PolicyContext
from cadelac.policies.mpc import MPCPolicy
from cadelac.policies.registry import register_policy


@register_policy("ekf")
class EKFMPCPolicy(MPCPolicy):
    """The EKF predicts with the torque actually applied over the last period."""

    name = "ekf"
    controller: EKFMPCController

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self.controller = ekf_mpc(self.nominal, self.settings)

    def _observe(self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None) -> None:
        if tau_prev is not None:
            self.controller.set_applied_torque(tau_prev)

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        est = self.controller.estimate
        return np.zeros(self.nominal.nq) if est is None else -np.asarray(est.tau_ext)
