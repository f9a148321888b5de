"""``lqr``: the data-collection LQR as an evaluation baseline (nominal model, no MPC).

``tau = ComputedTorqueLQR(q, qd; q_ref_0, qd_ref_0, qdd_ref_0)`` [N·m]: computed torque on
the nominal model with LQR gains on the tracking error (:mod:`cadelac.control.lqr`).
"""

from __future__ import annotations

import time

import numpy as np

from cadelac.control.lqr import ComputedTorqueLQR
from cadelac.policies.base import Policy, PolicyContext, PolicyStep
from cadelac.policies.registry import register_policy


@register_policy("lqr")
class LQRPolicy(Policy):
    """Tracks the reference's first node; takes no options."""

    name = "lqr"

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self._lqr = ComputedTorqueLQR(context.nominal, context.dt)

    def act(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
        tau_prev: np.ndarray | None,
    ) -> PolicyStep:
        t0 = time.perf_counter()
        tau = self._lqr(q, qd, q_ref[0], qd_ref[0], qdd_ref[0])
        ms = (time.perf_counter() - t0) * 1e3
        return PolicyStep(tau, ms, ms)
