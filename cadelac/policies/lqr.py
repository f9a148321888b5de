"""``lqr``: the data-collection LQR as an evaluation baseline (nominal model, no MPC).

``tau = ComputedTorqueLQR(q, qd; q_ref_0, qd_ref_0, qdd_ref_0)`` [N·m]: computed torque on
the nominal model with LQR gains on the tracking error (:mod:`cadelac.control.lqr`). Its
weights are the data collection's defaults (the paper's ``Q = 100 I``); ``-o lqr.KEY=VALUE``
sets any :class:`~cadelac.control.lqr.LQRConfig` field, e.g. ``-o lqr.position_weight=1e4`` for
the project's earlier weights (``--config deviations``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from cadelac.control.lqr import ComputedTorqueLQR, LQRConfig
from cadelac.policies.base import Policy, PolicyContext, PolicyStep, settings_option
from cadelac.policies.registry import register_policy


def _lqr_config(options: Mapping[str, Any] | None) -> LQRConfig:
    """:class:`LQRConfig` from the ``lqr`` option (see :func:`settings_option`)."""
    return settings_option(options, "lqr", LQRConfig(), "lqr={position_weight: 1e4}")


@register_policy("lqr")
class LQRPolicy(Policy):
    """Tracks the reference's first node with the data-collection LQR (option ``lqr``)."""

    name = "lqr"
    OPTIONS: ClassVar[tuple[str, ...]] = ("lqr",)

    def __init__(self, context: PolicyContext) -> None:
        super().__init__(context)
        self._lqr = ComputedTorqueLQR(context.nominal, context.dt, _lqr_config(context.options))

    @classmethod
    def check_options(cls, options: Mapping[str, Any], *, dt: float, horizon: int) -> None:
        super().check_options(options, dt=dt, horizon=horizon)
        _lqr_config(options)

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
        tau = self._lqr(q, qd, q_ref[0], qd_ref[0], qdd_ref[0])
        ms = (time.perf_counter() - t0) * 1e3
        return PolicyStep(tau, ms, ms)
