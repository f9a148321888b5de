"""The four prediction models behind one interface: what the MPC integrates over the horizon.

=============  =====================================================  ==================
name           forward dynamics, M qdd = u + tau_ext - n              context per step
=============  =====================================================  ==================
``nominal``    Pinocchio-equivalent rigid body, no payload            none
``ekf``        nominal + external torque ``tau_ext = J^T F^``          ``tau_ext`` (nq,)
``cadelac``    ``(H + H~) qdd = u - c - g - c~ - g~``                  ``z`` (nz,)
``oracle``     nominal with the true payload appended to the EE       none (set_payload)
=============  =====================================================  ==================

All four are an :class:`~cadelac.control.arm_ode.ArmODE` plus a parameter vector; the
nominal, ekf and oracle models share one compiled library (the payload and ``tau_ext``
are parameters), so changing the oracle's payload between episodes costs nothing. The
CaDeLaC model's residual weights are, by default, an input too (``theta``, set once per
model): every trained model of one architecture shares one compiled library.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import casadi as ca
import numpy as np

from cadelac.control.arm_ode import ArmODE
from cadelac.control.residual import ResidualFunctions
from cadelac.control.settings import ResidualWeights
from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import NO_PAYLOAD, Payload


class PredictionModel(ABC):
    """An ``ArmODE`` and the map from the per-step context to its parameters."""

    name: str = ""

    def __init__(self, ode: ArmODE) -> None:
        self.ode = ode

    @property
    def nominal(self) -> NominalModel:
        return self.ode.nominal

    @abstractmethod
    def parameters(
        self, *, z: np.ndarray | None = None, tau_ext: np.ndarray | None = None
    ) -> np.ndarray:
        """Parameter vector for this step's context.

        Raises:
            ConfigError: for a missing or unexpected context.
        """

    def gravity_model(self) -> NominalModel:
        """Pinocchio model whose gravity the PD fallback compensates."""
        return self.ode.nominal

    @property
    def theta(self) -> np.ndarray:
        """The residual's weights for a parametric residual, else an empty array."""
        res = self.ode.residual
        return np.zeros(0) if res is None or res.theta is None else res.theta


class NominalPrediction(PredictionModel):
    name = "nominal"

    def parameters(
        self, *, z: np.ndarray | None = None, tau_ext: np.ndarray | None = None
    ) -> np.ndarray:
        if z is not None or tau_ext is not None:
            raise ConfigError("the nominal model takes no context (z / tau_ext)")
        return self.ode.layout.pack()


class ExternalTorquePrediction(PredictionModel):
    """Nominal plus an external joint torque held constant over the horizon [N·m]."""

    name = "ekf"

    def parameters(
        self, *, z: np.ndarray | None = None, tau_ext: np.ndarray | None = None
    ) -> np.ndarray:
        if z is not None:
            raise ConfigError("the external-torque model takes no context z")
        return self.ode.layout.pack(tau_ext=tau_ext)


class ResidualPrediction(PredictionModel):
    """Nominal plus the context-aware residual DeLaN with ``z`` held over the horizon."""

    name = "cadelac"

    def __init__(self, ode: ArmODE) -> None:
        if not ode.has_residual:
            raise ConfigError("ResidualPrediction needs an ArmODE with a residual")
        super().__init__(ode)

    def parameters(
        self, *, z: np.ndarray | None = None, tau_ext: np.ndarray | None = None
    ) -> np.ndarray:
        if tau_ext is not None:
            raise ConfigError("the CaDeLaC model takes no tau_ext")
        if z is None:
            raise ConfigError("the CaDeLaC model needs the context z at every step")
        return self.ode.layout.pack(z=z)

    def residual_torque_function(self) -> ca.Function:
        """``(q, qd, qdd, z) -> tau~`` [N·m]: the residual exactly as this model uses it
        (inertia scale and projection included), for logging its predictions."""
        return self.ode.residual_torque_function()


class OraclePrediction(PredictionModel):
    """The nominal arm with the true payload (point mass at the EE) appended."""

    name = "oracle"

    def __init__(self, ode: ArmODE, payload: Payload = NO_PAYLOAD) -> None:
        super().__init__(ode)
        self.set_payload(payload)

    def set_payload(self, payload: Payload) -> None:
        """Change the payload (no recompilation: it is a model parameter)."""
        if not isinstance(payload, Payload):
            raise ConfigError(f"payload must be a Payload, got {type(payload).__name__}")
        self.payload = payload
        # Built on first use (the PD fallback): a loaded Pinocchio model is a URDF parse,
        # too slow for a payload that changes every step (the ``rls`` policy).
        self._gravity: NominalModel | None = None

    def parameters(
        self, *, z: np.ndarray | None = None, tau_ext: np.ndarray | None = None
    ) -> np.ndarray:
        if z is not None or tau_ext is not None:
            raise ConfigError("the oracle model takes no context (z / tau_ext)")
        return self.ode.layout.pack(payload=self.payload)

    def gravity_model(self) -> NominalModel:
        if self._gravity is None:
            self._gravity = self.ode.nominal.with_payload(self.payload)
        return self._gravity


def build_prediction_model(
    name: str,
    nominal: NominalModel,
    residual: ResidualFunctions | None = None,
    payload: Payload = NO_PAYLOAD,
    residual_weights: ResidualWeights = "parameter",
    residual_inertia_scale: float = 1.0,
    residual_projection: bool = False,
) -> PredictionModel:
    """The prediction model ``name`` (nominal, ekf, cadelac, oracle) on the unloaded arm.

    ``residual_weights``: the residual's form (see
    :meth:`~cadelac.control.residual.ResidualFunctions.coerce`); ``residual_inertia_scale``
    and ``residual_projection``: see :class:`~cadelac.control.settings.MPCSettings`.
    """
    if name == "cadelac":
        if residual is None:
            raise ConfigError("the 'cadelac' model needs a residual model")
        res = ResidualFunctions.coerce(residual, residual_weights)
        ode = ArmODE(
            nominal,
            res,
            inertia_scale=residual_inertia_scale,
            flange_projection=residual_projection,
        )
        return ResidualPrediction(ode)
    if residual is not None:
        raise ConfigError(f"the {name!r} model takes no residual")
    ode = ArmODE(nominal)
    if name == "nominal":
        return NominalPrediction(ode)
    if name == "ekf":
        return ExternalTorquePrediction(ode)
    if name == "oracle":
        return OraclePrediction(ode, payload)
    raise ConfigError(f"unknown prediction model {name!r}; choose nominal, ekf, cadelac, oracle")
