"""``nominal``: the MPC on the nominal model; it predicts no residual torque."""

from __future__ import annotations

from cadelac.control.controllers import nominal_mpc
from cadelac.policies.base import PolicyContext
from cadelac.policies.mpc import MPCPolicy
from cadelac.policies.registry import register_policy


@register_policy("nominal")
class NominalMPCPolicy(MPCPolicy):
    """MPC with ``H qdd + C qd + g = tau`` of the unloaded arm as its prediction model."""

    name = "nominal"

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self.controller = nominal_mpc(self.nominal, self.settings)
