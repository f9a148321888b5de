"""``ekf`` and ``ekf-paper``: EKF-MPC, the EKF's external torque held over the MPC's horizon.

The model is ``H qdd + C qd + g = tau + J^T W^``, so the residual it predicts is
``tau - tau_nom = -J^T W^`` [N·m] with the estimate of the last step.

* ``ekf-paper`` is the paper's filter to the letter: a force at the EE, the noise levels of its
  Appendix B (:class:`~cadelac.control.settings.EKFSettings` defaults).
* ``ekf`` is the best honest variant of the same idea: the full wrench at the EE (an offset
  payload's weight also exerts a moment there) with noise levels tuned on *training*
  environments only (:data:`~cadelac.control.settings.TUNED_EKF`, chosen by
  ``bench/tune_ekf.py``).

Either takes the option ``ekf`` (a mapping of ``EKFSettings`` fields) on top of its settings.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from cadelac.control.controllers import ekf_mpc
from cadelac.control.ekf_controller import EKFMPCController
from cadelac.control.settings import TUNED_EKF, EKFSettings
from cadelac.policies.base import PolicyContext, settings_option
from cadelac.policies.mpc import MPCPolicy
from cadelac.policies.registry import register_policy


def _ekf_settings(base: EKFSettings, options: Mapping[str, Any] | None) -> EKFSettings:
    """``base`` with the fields of the ``ekf`` option replaced (see :func:`settings_option`)."""
    return settings_option(options, "ekf", base, "ekf={wrench: true}")


class _EKFPolicy(MPCPolicy):
    """The EKF predicts with the torque actually applied over the last period."""

    OPTIONS: ClassVar[tuple[str, ...]] = ("mpc", "ekf")
    BASE: ClassVar[EKFSettings] = EKFSettings()
    controller: EKFMPCController

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self.ekf_settings = _ekf_settings(self.BASE, context.options)
        self.controller = ekf_mpc(self.nominal, self.settings, self.ekf_settings)

    @classmethod
    def check_options(cls, options: Mapping[str, Any], *, dt: float, horizon: int) -> None:
        super().check_options(options, dt=dt, horizon=horizon)
        _ekf_settings(cls.BASE, options)

    def _observe(self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None) -> None:
        if tau_prev is not None:
            self.controller.set_applied_torque(tau_prev)

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        est = self.controller.estimate
        return np.zeros(self.nominal.nq) if est is None else -np.asarray(est.tau_ext)


@register_policy("ekf-paper")
class PaperEKFMPCPolicy(_EKFPolicy):
    """The paper's EKF-MPC: force at the EE, Appendix B's noise levels."""

    name = "ekf-paper"
    BASE = EKFSettings()


@register_policy("ekf")
class EKFMPCPolicy(_EKFPolicy):
    """EKF-MPC with a wrench at the EE and noise levels tuned on training environments."""

    name = "ekf"
    BASE = TUNED_EKF
