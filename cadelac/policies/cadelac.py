"""``cadelac``: the MPC on nominal + the context-aware residual DeLaN of a trained run.

At every step the residual history ``(q, qd, tau - tau_nom)`` of the last ``n_h`` samples
is encoded into the context ``z_k`` (low-passed at ``z_cutoff_hz``,
:class:`~cadelac.online.context.ContextEstimator`) and held over the horizon of the model
``(H + H~(q, z)) qdd = tau - c - g - c~(q, qd, z) - g~(q, z) - d~(qd)`` (``d~``: the
friction term, zero without one). The residual it predicts is ``H~ qdd + c~ + g~ + d~`` at the
``z_k`` used for that step, exactly as the MPC uses it
(projection and inertia scale included).

``--option context=payload`` is a diagnosis for simulated evaluation, not a controller: for a
run trained with ``context_supervision > 0`` it replaces the taught context entries
``z_1..z_4`` by the true payload's standardised point mass ``p = ((m, m c) - mean) * scale``
(the run's ``context_standardisation``), told by the loop as the oracle is, and keeps the
encoder's other entries. Against the default (``context=encoder``) it says how much of what the
controller misses is the encoder's estimate of the payload, and how much the residual's map
from the payload to torque.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cadelac.config import coerce
from cadelac.control.controllers import cadelac_mpc, nominal_mpc
from cadelac.control.mpc import MPCController, MPCStepResult
from cadelac.control.prediction_models import ResidualPrediction
from cadelac.errors import ConfigError
from cadelac.io.payload_context import PayloadStandardisation, point_mass
from cadelac.policies.base import PolicyContext
from cadelac.policies.mpc import MPCPolicy
from cadelac.policies.registry import register_policy
from cadelac.robot.payload import Payload

Z_CUTOFF_HZ = 2.0
"""Default cut-off of the context's first-order low-pass [Hz]."""

CONTEXT_SOURCES = ("encoder", "payload")
"""Values of the ``context`` option: the encoder's ``z`` (the controller), or its taught
entries replaced by the true payload (a diagnosis; module docstring)."""


@register_policy("cadelac")
class CaDeLaCPolicy(MPCPolicy):
    """Needs a trained run (``PolicyContext.run_dir``); options ``mpc`` and ``z_cutoff_hz``.

    Until the history holds ``n_h`` measured samples the encoder would see padding it was
    never trained on, and a context from it can ask for absurd residual torques (seen:
    -45 N·m on joint 7 at rest). The policy therefore starts as the nominal MPC ("no
    evidence, no residual") and switches once the window is full.
    """

    name = "cadelac"
    OPTIONS: ClassVar[tuple[str, ...]] = ("mpc", "z_cutoff_hz", "context")
    NEEDS_RUN = True
    controller: MPCController

    @classmethod
    def check_options(cls, options: Mapping[str, Any], *, dt: float, horizon: int) -> None:
        """``mpc`` as for every MPC policy; ``z_cutoff_hz`` finite, in (0, 1 / (2 dt)] (the
        context's low-pass below the MPC's Nyquist rate); ``context`` one of
        :data:`CONTEXT_SOURCES`."""
        super().check_options(options, dt=dt, horizon=horizon)
        source = options.get("context", "encoder")
        if source not in CONTEXT_SOURCES:
            raise ConfigError(
                f"--option context must be one of {', '.join(CONTEXT_SOURCES)}, got {source!r}"
            )
        if "z_cutoff_hz" in options:
            nyquist = 0.5 / dt
            x = coerce(options["z_cutoff_hz"], float, "--option z_cutoff_hz")
            if not 0.0 < x <= nyquist:
                raise ConfigError(f"--option z_cutoff_hz must be in (0, {nyquist:g}] Hz, got {x:g}")

    @classmethod
    def uses_true_payload(cls, options: Mapping[str, Any]) -> bool:
        return options.get("context", "encoder") == "payload"

    @classmethod
    def check_run(cls, run_dir: Path, options: Mapping[str, Any]) -> None:
        """``context=payload`` needs the run's recorded standardisation."""
        if cls.uses_true_payload(options):
            PayloadStandardisation.from_run(run_dir)

    def __init__(self, context: PolicyContext) -> None:
        if context.run_dir is None:
            raise ConfigError("the cadelac controller needs --run DIR (a trained run)")
        super().__init__(context)
        import torch

        from cadelac.dynamics.export import export_residual
        from cadelac.dynamics.runtime import (
            ContextEncoderRuntime,
            load_model,
            load_model_bytes,
        )
        from cadelac.online.context import ContextEstimator

        # One sequence per step: extra intra-op threads only add wake-up latency.
        torch.set_num_threads(1)
        if context.checkpoint is not None:  # shared by the executor: the same weights
            model = load_model_bytes(context.checkpoint, str(context.run_dir))
        else:
            model = load_model(Path(context.run_dir))
        runtime = ContextEncoderRuntime(model)
        options = dict(context.options or {})
        self.estimator = ContextEstimator(
            self.nominal,
            runtime.encode,
            runtime.n_history,
            runtime.nz,
            context.dt,
            float(options.get("z_cutoff_hz", Z_CUTOFF_HZ)),
        )
        self._z = np.zeros(runtime.nz)
        self._standardisation = (
            PayloadStandardisation.from_run(context.run_dir)
            if options.get("context", "encoder") == "payload"
            else None
        )
        # the taught entries for the unloaded arm until the loop tells the payload
        self._p = (
            None
            if self._standardisation is None
            else self._standardisation.apply(np.zeros(len(self._standardisation.mean)))
        )
        self.controller = cadelac_mpc(self.nominal, export_residual(model), self.settings)
        prediction = self.controller.model
        assert isinstance(prediction, ResidualPrediction)
        self._residual = prediction.residual_torque_function()
        self._warmup = nominal_mpc(self.nominal, self.settings)
        self._warm = False

    @property
    def warmup_steps(self) -> int:
        # The encoder runs first once the history holds a residual (torch initialises its
        # kernels then), and the residual MPC only once the history is full.
        return self.estimator.history.n + 2

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.controller.reset(q, qd)
        self.estimator.reset()
        self._warmup.reset(q, qd)
        self._warm = False

    def set_true_payload(self, payload: Payload) -> None:
        if self._standardisation is not None:
            self._p = self._standardisation.apply(point_mass(payload.mass, payload.com_array))

    def _observe(self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None) -> None:
        z = self.estimator.update(q, qd, tau_prev)
        if self._p is not None:
            z = np.array(z, dtype=float)
            z[: self._p.shape[0]] = self._p
        self._z = z

    def _solve(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
    ) -> MPCStepResult:
        if not self._warm and self.estimator.history.full:
            self._warm = True
            self.controller.reset(q, qd)
        if not self._warm:
            return self._warmup.step(q, qd, q_ref, qd_ref, qdd_ref=qdd_ref)
        return self.controller.step(q, qd, q_ref, qd_ref, z=self._z, qdd_ref=qdd_ref)

    def context(self) -> np.ndarray | None:
        return self._z.copy()

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        if not self._warm:
            return np.zeros(self.nominal.nq)  # the nominal MPC was in charge
        return np.asarray(self._residual(q, qd, qdd, self._z)).ravel()
