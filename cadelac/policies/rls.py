"""``rls``: the MPC on the nominal model plus an online least-squares payload estimate.

The classical adaptive baseline: :class:`~cadelac.online.payload_rls.PayloadRLS` identifies
the payload's inertial parameters (and the joints' friction, as nuisance parameters) from the
measured ``q, qd``, the finite-difference ``qdd`` and ``tau - tau_nom`` of every period, and
the MPC predicts with the oracle's model, the nominal arm with a point-mass payload at the
hand, set to the current consistent estimate before each solve. Once the estimate is right it
behaves like ``oracle``; it knows nothing the loop does not measure.

The residual it predicts is the estimated payload's ``RNEA_payload - RNEA_nominal`` [N·m]
(what its MPC model adds; the friction estimate stays inside the estimator, as the oracle's
model has none either).

Option ``rls``: a mapping of :class:`~cadelac.online.payload_rls.RLSConfig` fields.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from cadelac.control.controllers import oracle_mpc
from cadelac.control.prediction_models import OraclePrediction
from cadelac.online.payload_rls import PayloadRLS, RLSConfig, point_mass_parameters
from cadelac.policies.base import PolicyContext, settings_option
from cadelac.policies.mpc import MPCPolicy
from cadelac.policies.registry import register_policy
from cadelac.robot.payload import NO_PAYLOAD, Payload


def _rls_config(options: Mapping[str, Any] | None) -> RLSConfig:
    """:class:`RLSConfig` from the ``rls`` option (see :func:`settings_option`), e.g. a
    forgetting factor outside (0, 1] is refused."""
    return settings_option(options, "rls", RLSConfig(), "rls={forgetting: 0.99}")


@register_policy("rls")
class RLSMPCPolicy(MPCPolicy):
    """Online payload identification feeding the oracle's payload model."""

    name = "rls"
    OPTIONS: ClassVar[tuple[str, ...]] = ("mpc", "rls")

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self.rls = PayloadRLS(self.nominal, _rls_config(context.options))
        self.controller = oracle_mpc(self.nominal, NO_PAYLOAD, self.settings)
        model = self.controller.model
        assert isinstance(model, OraclePrediction)
        self._model = model
        self._payload = NO_PAYLOAD
        self._pi = point_mass_parameters(NO_PAYLOAD)

    @classmethod
    def check_options(cls, options: Mapping[str, Any], *, dt: float, horizon: int) -> None:
        super().check_options(options, dt=dt, horizon=horizon)
        _rls_config(options)

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        super().reset(q, qd)
        self.rls.reset()
        self._set(NO_PAYLOAD)

    def _set(self, payload: Payload) -> None:
        if payload != self._payload:
            self._payload = payload
            self._pi = point_mass_parameters(payload)
            self._model.set_payload(payload)

    @property
    def payload_estimate(self) -> Payload:
        """The point-mass payload its MPC used at the last step."""
        return self._payload

    def _observe(self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None) -> None:
        self.rls.observe(q, qd, tau_prev, self.dt)
        self._set(self.rls.payload())

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        # RNEA_loaded - RNEA_nominal through the regressor (linear in the payload's
        # parameters): no loaded model is built for an estimate that changes every step.
        return self.rls.payload_torque(q, qd, qdd, self._pi)
