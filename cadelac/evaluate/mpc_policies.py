"""The MPC controllers of :mod:`cadelac.control` as evaluation policies.

``nominal``, ``ekf``, ``cadelac`` and ``oracle`` share one adapter; they differ in the
prediction model and in what they tell about the residual torque they expect:

* nominal: zero;
* EKF-MPC: ``tau - tau_nom = -J^T F^`` (the model is ``H qdd + C qd + g = tau + J^T F``);
* CaDeLaC: the DeLaN ``H~ qdd + c~ + g~`` at the context ``z_k`` used for that step;
* oracle: ``RNEA_payload(q, qd, qdd) - RNEA_nominal(q, qd, qdd)`` with the true payload.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cadelac.errors import ConfigError
from cadelac.evaluate.policy import PolicyContext, PolicyStep, register_policy
from cadelac.robot.payload import NO_PAYLOAD, Payload


class MPCPolicy:
    """One adapter for every MPC controller (see the module docstring)."""

    def __init__(self, name: str, context: PolicyContext) -> None:
        from cadelac.control.registry import make_controller
        from cadelac.control.settings import MPCSettings

        self.name = name
        self.nominal = context.nominal
        self.dt = context.dt
        options: dict[str, Any] = dict(context.options or {})
        settings = MPCSettings(horizon=context.horizon, dt=context.dt, **options.get("mpc", {}))
        self._payload = NO_PAYLOAD
        self._oracle_model = self.nominal
        self.context = None
        self._residual = None
        self._z = None
        residual = None
        if name == "cadelac":
            if context.run_dir is None:
                raise ConfigError("the cadelac controller needs --run DIR (a trained run)")
            import torch

            from cadelac.dynamics.export import export_residual
            from cadelac.dynamics.runtime import ContextEncoderRuntime, load_model
            from cadelac.online.context import ContextEstimator

            # One sequence per step: extra intra-op threads only add wake-up latency (measured
            # 2.4 ms per encode inside the loop with 2 threads, 0.45 ms with 1).
            torch.set_num_threads(1)
            model = load_model(Path(context.run_dir))
            runtime = ContextEncoderRuntime(model)
            residual = export_residual(model)
            self.context = ContextEstimator(
                self.nominal,
                runtime.encode,
                runtime.n_history,
                runtime.nz,
                context.dt,
                float(options.get("z_cutoff_hz", 2.0)),
            )
            self._z = np.zeros(runtime.nz)
        self.controller = make_controller(
            name,
            self.nominal.spec,
            settings=settings,
            residual=residual,
            payload=NO_PAYLOAD if name == "oracle" else None,
            nominal=self.nominal,
        )
        if name == "cadelac":  # the residual as the MPC uses it (projection, scale)
            self._residual = self.controller.model.ode.residual_torque_function()  # type: ignore[attr-defined]
        # Until the history holds n_h measured samples the encoder would see padding it was
        # never trained on, and a context from it can ask for absurd residual torques (seen:
        # -45 N·m on joint 7 at rest). CaDeLaC therefore starts as the nominal MPC ("no
        # evidence, no residual") and switches once the window is full.
        self._warmup = (
            make_controller("nominal", self.nominal.spec, settings=settings, nominal=self.nominal)
            if name == "cadelac"
            else None
        )
        self._warm = False

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.controller.reset(q, qd)
        if self.context is not None:
            self.context.reset()
        if self._warmup is not None:
            self._warmup.reset(q, qd)
            self._warm = False

    def act(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
        tau_prev: np.ndarray | None,
    ) -> PolicyStep:
        import time

        t0 = time.perf_counter()
        z = None
        if self.context is not None:
            z = self._z = self.context.update(q, qd, tau_prev)
        if self.name == "ekf" and tau_prev is not None:
            self.controller.set_applied_torque(tau_prev)  # type: ignore[attr-defined]
        t_ctx = time.perf_counter() - t0
        controller = self.controller
        if self._warmup is not None and self.context is not None:
            if not self._warm and self.context.history.full:
                self._warm = True
                self.controller.reset(q, qd)
            if not self._warm:
                controller, z = self._warmup, None
        # The MPC takes one reference acceleration per interval (N), not per node (N + 1).
        out = controller.step(q, qd, q_ref, qd_ref, z=z, qdd_ref=qdd_ref[:-1])
        return PolicyStep(
            tau=out.tau,
            total_ms=1e3 * (out.t_total + t_ctx),
            model_ms=1e3 * out.t_model,
            status=out.status,
            fallback=out.status != "ok",
            iterations=out.qp_iterations,
        )

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        if self._warmup is not None and not self._warm:
            return np.zeros(self.nominal.nq)  # the nominal MPC was in charge
        if self.name == "cadelac" and self._residual is not None and self._z is not None:
            return np.asarray(self._residual(q, qd, qdd, self._z)).ravel()
        if self.name == "ekf":
            est = getattr(self.controller, "estimate", None)
            return np.zeros(self.nominal.nq) if est is None else -np.asarray(est.tau_ext)
        if self.name == "oracle":
            return self._oracle_model.rnea(q, qd, qdd) - self.nominal.rnea(q, qd, qdd)
        return np.zeros(self.nominal.nq)

    def set_true_payload(self, payload: Payload) -> None:
        if self.name != "oracle" or payload == self._payload:
            return
        self._payload = payload
        self._oracle_model = self.nominal.with_payload(payload)
        self.controller.model.set_payload(payload)  # type: ignore[attr-defined]


def _factory(name: str) -> Callable[[PolicyContext], MPCPolicy]:
    def make(context: PolicyContext) -> MPCPolicy:
        return MPCPolicy(name, context)

    return make


for _name in ("nominal", "ekf", "cadelac", "oracle"):
    register_policy(_name)(_factory(_name))
