"""``oracle``: the MPC on the nominal model with the true payload, told by the loop.

The residual it predicts is ``RNEA_payload(q, qd, qdd) - RNEA_nominal(q, qd, qdd)`` [N·m].
"""

from __future__ import annotations

import numpy as np

from cadelac.control.controllers import oracle_mpc
from cadelac.control.prediction_models import OraclePrediction
from cadelac.policies.base import PolicyContext
from cadelac.policies.mpc import MPCPolicy
from cadelac.policies.registry import register_policy
from cadelac.robot.payload import NO_PAYLOAD, Payload


@register_policy("oracle")
class OracleMPCPolicy(MPCPolicy):
    """An upper bound: its model knows the payload (a parameter, so changing it is free)."""

    name = "oracle"

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self.controller = oracle_mpc(self.nominal, NO_PAYLOAD, self.settings)
        model = self.controller.model
        assert isinstance(model, OraclePrediction)
        self._model = model
        self._payload = NO_PAYLOAD
        self._loaded = self.nominal

    def set_true_payload(self, payload: Payload) -> None:
        if payload == self._payload:
            return
        self._payload = payload
        self._loaded = self.nominal.with_payload(payload)
        self._model.set_payload(payload)

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return self._loaded.rnea(q, qd, qdd) - self.nominal.rnea(q, qd, qdd)
