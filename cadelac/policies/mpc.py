"""What the MPC policies share: settings from the ``mpc`` option, the step and its timing.

Each MPC policy (:mod:`~cadelac.policies.nominal`, :mod:`~cadelac.policies.ekf`,
:mod:`~cadelac.policies.oracle`, :mod:`~cadelac.policies.cadelac`) builds its own controller
and differs only in what it observes before the solve (:meth:`MPCPolicy._observe`), how it
solves (:meth:`MPCPolicy._solve`) and which residual torque it predicts.

The MPC's settings are :class:`~cadelac.control.settings.MPCSettings` with ``horizon`` and
``dt`` from the loop and any other field from the ``mpc`` option (a mapping).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from cadelac.control.ekf_controller import EKFMPCController
from cadelac.control.mpc import MPCController, MPCStepResult
from cadelac.control.settings import MPCSettings
from cadelac.errors import CadelacError, ConfigError
from cadelac.policies.base import Policy, PolicyContext, PolicyStep


def mpc_settings(options: Mapping[str, Any] | None, *, dt: float, horizon: int) -> MPCSettings:
    """``MPCSettings(horizon, dt, **options["mpc"])``."""
    return MPCSettings(horizon=horizon, dt=dt, **dict(options or {}).get("mpc", {}))


class MPCPolicy(Policy):
    """The SQP-RTI MPC of :mod:`cadelac.control` in closed loop (see the module docstring)."""

    OPTIONS: ClassVar[tuple[str, ...]] = ("mpc",)
    controller: MPCController | EKFMPCController

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self.dt = context.dt
        self.settings = mpc_settings(context.options, dt=context.dt, horizon=context.horizon)

    @classmethod
    def check_options(cls, options: Mapping[str, Any], *, dt: float, horizon: int) -> None:
        """``mpc``: a mapping of :class:`MPCSettings` fields other than ``horizon`` and ``dt``
        (the loop's), built here so that a bad value is refused before anything starts."""
        mpc = options.get("mpc", {})
        if not isinstance(mpc, Mapping):
            raise ConfigError(
                f"--option mpc must be a mapping of MPC settings, e.g. mpc={{r_weight: [...]}}, "
                f"got {mpc!r}"
            )
        valid = [f.name for f in dataclasses.fields(MPCSettings) if f.name not in ("horizon", "dt")]
        unknown = [str(k) for k in mpc if k not in valid]
        if unknown:
            raise ConfigError(
                f"unknown --option mpc key {', '.join(map(repr, unknown))}; valid: "
                f"{', '.join(valid)} (horizon and dt are the deploy loop's, or the evaluation's)"
            )
        try:
            MPCSettings(horizon=horizon, dt=dt, **mpc)
        except CadelacError as exc:
            raise ConfigError(f"--option mpc: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"--option mpc: invalid value ({exc})") from None

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.controller.reset(q, qd)

    def act(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
        tau_prev: np.ndarray | None,
    ) -> PolicyStep:
        t0 = time.perf_counter()
        self._observe(q, qd, tau_prev)
        t_ctx = time.perf_counter() - t0
        # The MPC takes one reference acceleration per interval (N), not per node (N + 1).
        out = self._solve(q, qd, q_ref, qd_ref, qdd_ref[:-1])
        return PolicyStep(
            tau=out.tau,
            total_ms=1e3 * (out.t_total + t_ctx),
            model_ms=1e3 * out.t_model,
            status=out.status,
            fallback=out.status != "ok",
            iterations=out.qp_iterations,
        )

    def _observe(self, q: np.ndarray, qd: np.ndarray, tau_prev: np.ndarray | None) -> None:
        """Update the per-step context from the measurement (timed with the step)."""

    def _solve(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
    ) -> MPCStepResult:
        """One MPC step; ``qdd_ref`` is (N, nq) [rad/s²]."""
        return self.controller.step(q, qd, q_ref, qd_ref, qdd_ref=qdd_ref)
