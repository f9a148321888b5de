"""The four MPC controllers, one typed builder each (no name switch, no keyword union).

* :func:`nominal_mpc`: MPC on the nominal model;
* :func:`ekf_mpc`: EKF-estimated external torque ``tau_ext = J^T F^`` held over the
  horizon (EKF-MPC);
* :func:`cadelac_mpc`: MPC on nominal + context-aware residual DeLaN, ``(H + H~) qdd =
  tau - c - g - c~ - g~``; pass the context ``z`` to every ``step``;
* :func:`oracle_mpc`: MPC on the nominal model with the true payload (change it with
  ``ctrl.model.set_payload``).

Each returns a controller with ``reset(q, qd)`` and ``step(q, qd, q_ref, qd_ref, ...)``
taking ``q_ref, qd_ref`` of shape (N+1, nq) at the control period. Which controller serves
which named policy is :mod:`cadelac.policies`' business.
"""

from __future__ import annotations

from typing import Any

from cadelac.control.ekf_controller import EKFMPCController
from cadelac.control.mpc import MPCController
from cadelac.control.prediction_models import build_prediction_model
from cadelac.control.settings import EKFSettings, MPCSettings
from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import NO_PAYLOAD, Payload


def nominal_mpc(nominal: NominalModel, settings: MPCSettings | None = None) -> MPCController:
    """The MPC on the unloaded nominal model (default settings: the paper's)."""
    return MPCController(build_prediction_model("nominal", nominal), settings or MPCSettings())


def ekf_mpc(
    nominal: NominalModel,
    settings: MPCSettings | None = None,
    ekf_settings: EKFSettings | None = None,
) -> EKFMPCController:
    """EKF-MPC: the external-force EKF feeding ``tau_ext`` [N·m] to the MPC every step."""
    mpc = MPCController(build_prediction_model("ekf", nominal), settings or MPCSettings())
    return EKFMPCController(mpc, ekf_settings)


def cadelac_mpc(
    nominal: NominalModel, residual: Any, settings: MPCSettings | None = None
) -> MPCController:
    """The MPC on nominal + residual DeLaN.

    Args:
        residual: a ``ResidualFunctions`` or the export object with ``H_res, c_res, g_res,
            tau_res``; used in the form ``settings.residual_weights`` with
            ``settings.residual_inertia_scale`` and ``settings.residual_projection``.

    Raises:
        ConfigError: no residual.
    """
    if residual is None:
        raise ConfigError("the 'cadelac' controller needs residual=... (the exported DeLaN)")
    s = settings or MPCSettings()
    model = build_prediction_model(
        "cadelac",
        nominal,
        residual=residual,
        residual_weights=s.residual_weights,
        residual_inertia_scale=s.residual_inertia_scale,
        residual_projection=s.residual_projection == "flange",
    )
    return MPCController(model, s)


def oracle_mpc(
    nominal: NominalModel, payload: Payload = NO_PAYLOAD, settings: MPCSettings | None = None
) -> MPCController:
    """The MPC on the nominal model with ``payload`` appended at the EE (a model parameter:
    changing it later recompiles nothing)."""
    return MPCController(
        build_prediction_model("oracle", nominal, payload=payload), settings or MPCSettings()
    )
