"""EKF-MPC: the external-force EKF feeding ``tau_ext = J^T F^`` to the MPC every step."""

from __future__ import annotations

import time

import numpy as np

from cadelac.control.ekf import ExternalForceEKF, ForceEstimate
from cadelac.control.mpc import MPCController, MPCStepResult
from cadelac.control.prediction_models import ExternalTorquePrediction
from cadelac.control.settings import EKFSettings
from cadelac.errors import ConfigError


class EKFMPCController:
    """MPC on the nominal + external-torque model with the EKF update before each solve.

    The EKF predicts with the torque applied over the last interval (the previous step's
    output, or what :meth:`set_applied_torque` reports if the caller applied another one).
    """

    def __init__(self, mpc: MPCController, settings: EKFSettings | None = None) -> None:
        if not isinstance(mpc.model, ExternalTorquePrediction):
            raise ConfigError("EKF-MPC needs an MPC on the external-torque ('ekf') model")
        self.mpc = mpc
        self.ekf = ExternalForceEKF(
            mpc.model.nominal, mpc.simulate_interval, mpc.model.ode.layout, settings
        )
        self._last_tau: np.ndarray | None = None
        self.estimate: ForceEstimate | None = None

    @property
    def name(self) -> str:
        return "ekf"

    @property
    def build_info(self):
        return self.mpc.build_info

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.mpc.reset(q, qd)
        self.ekf.reset(np.asarray(q, dtype=float), np.asarray(qd, dtype=float))
        self._last_tau = None
        self.estimate = None

    def set_applied_torque(self, tau: np.ndarray) -> None:
        """Tell the EKF which torque was actually applied over the last interval [N·m]."""
        self._last_tau = np.asarray(tau, dtype=float).copy()

    def inject_failure(self, count: int = 1, kind: str = "status") -> None:
        self.mpc.inject_failure(count, kind)  # type: ignore[arg-type]

    def step(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        *,
        qdd_ref: np.ndarray | None = None,
    ) -> MPCStepResult:
        """EKF update with ``(q, qd)``, then one MPC step with the estimated ``tau_ext``
        (it estimates ``tau_ext`` itself: there is no context to pass)."""
        t0 = time.perf_counter()
        self.estimate = est = self.ekf.update(
            np.asarray(q, dtype=float), np.asarray(qd, dtype=float), self._last_tau
        )
        t_ekf = time.perf_counter() - t0
        out = self.mpc.step(q, qd, q_ref, qd_ref, tau_ext=est.tau_ext, qdd_ref=qdd_ref)
        self._last_tau = out.tau.copy()
        return out._replace(t_total=out.t_total + t_ekf)
