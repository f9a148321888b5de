"""Controllers by name: ``make_controller("cadelac", spec=..., residual=..., settings=...)``.

Every controller has ``name``, ``reset(q, qd)`` and
``step(q, qd, q_ref, qd_ref, *, z=None, tau_ext=None, qdd_ref=None) -> MPCStepResult``
with ``q_ref, qd_ref`` of shape (N+1, nq) at the control period. Registered:

* ``nominal``: MPC on the nominal model.
* ``ekf``: EKF-estimated EE force as external torque (EKF-MPC).
* ``cadelac``: MPC on nominal + context-aware residual DeLaN (needs ``residual``; pass
  ``z`` at every step).
* ``oracle``: MPC on the nominal model with the true payload (``payload``; change it with
  ``ctrl.model.set_payload``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from cadelac.control.ekf_controller import EKFMPCController
from cadelac.control.mpc import MPCController, MPCStepResult
from cadelac.control.prediction_models import build_prediction_model
from cadelac.control.settings import EKFSettings, MPCSettings
from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec, get_robot


class Controller(Protocol):
    """What the evaluation loop needs from a controller."""

    @property
    def name(self) -> str: ...

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None: ...

    def step(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        *,
        z: np.ndarray | None = None,
        tau_ext: np.ndarray | None = None,
        qdd_ref: np.ndarray | None = None,
    ) -> MPCStepResult: ...


Factory = Callable[..., Controller]
_REGISTRY: dict[str, Factory] = {}


def register_controller(name: str) -> Callable[[Factory], Factory]:
    """Decorator registering ``factory(nominal, settings, **kwargs) -> Controller``."""

    def deco(factory: Factory) -> Factory:
        _REGISTRY[name] = factory
        return factory

    return deco


def available_controllers() -> list[str]:
    return sorted(_REGISTRY)


@register_controller("nominal")
def _nominal(nominal: NominalModel, settings: MPCSettings, **kw: Any) -> Controller:
    _reject(kw, "nominal")
    return MPCController(build_prediction_model("nominal", nominal), settings)


@register_controller("ekf")
def _ekf(
    nominal: NominalModel, settings: MPCSettings, ekf_settings: EKFSettings | None = None, **kw: Any
) -> Controller:
    _reject(kw, "ekf")
    return EKFMPCController(
        MPCController(build_prediction_model("ekf", nominal), settings), ekf_settings
    )


@register_controller("cadelac")
def _cadelac(
    nominal: NominalModel, settings: MPCSettings, residual: Any = None, **kw: Any
) -> Controller:
    _reject(kw, "cadelac")
    if residual is None:
        raise ConfigError("the 'cadelac' controller needs residual=... (the exported DeLaN)")
    model = build_prediction_model(
        "cadelac",
        nominal,
        residual=residual,
        residual_weights=settings.residual_weights,
        residual_inertia_scale=settings.residual_inertia_scale,
        residual_projection=settings.residual_projection == "flange",
    )
    return MPCController(model, settings)


@register_controller("oracle")
def _oracle(
    nominal: NominalModel, settings: MPCSettings, payload: Payload | None = None, **kw: Any
) -> Controller:
    _reject(kw, "oracle")
    return MPCController(
        build_prediction_model("oracle", nominal, payload=payload or NO_PAYLOAD), settings
    )


def _reject(kw: dict[str, Any], name: str) -> None:
    extra = {k for k, v in kw.items() if v is not None}
    if extra:
        raise ConfigError(f"controller {name!r} takes no {', '.join(sorted(extra))}")


def make_controller(
    name: str,
    spec: RobotSpec | str = "panda",
    *,
    settings: MPCSettings | None = None,
    residual: Any = None,
    payload: Payload | None = None,
    ekf_settings: EKFSettings | None = None,
    nominal: NominalModel | None = None,
) -> Controller:
    """Build the controller ``name`` for the robot ``spec``.

    Args:
        name: one of :func:`available_controllers`.
        spec: robot spec or registered robot name.
        settings: MPC settings (default: the paper's).
        residual: the residual model for ``cadelac`` (a ``ResidualFunctions`` or the
            export object with ``H_res, c_res, g_res, tau_res``).
        payload: the true payload for ``oracle``.
        ekf_settings: EKF noise settings for ``ekf``.
        nominal: a prebuilt unloaded ``NominalModel`` (default: built from ``spec``).

    Raises:
        ConfigError: unknown name, or an argument the controller does not take.
    """
    if name not in _REGISTRY:
        raise ConfigError(
            f"unknown controller {name!r}; available: {', '.join(available_controllers())}"
        )
    robot = get_robot(spec) if isinstance(spec, str) else spec
    nominal = nominal if nominal is not None else NominalModel(robot)
    kwargs: dict[str, Any] = {
        "residual": residual,
        "payload": payload,
        "ekf_settings": ekf_settings,
    }
    return _REGISTRY[name](nominal, settings or MPCSettings(), **kwargs)
