"""The controller interface the closed-loop evaluation drives, and its registry.

A :class:`Policy` is called once per control period with the measured state and the
reference over the horizon, returns the torque and its timing, and can tell which residual
torque its internal model predicts (zero for the nominal model) so that the residual-torque
prediction error can be measured along the closed loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import Payload


class PolicyStep(NamedTuple):
    """One control decision."""

    tau: np.ndarray  # (nq,) [N·m], already clamped to the limits
    total_ms: float  # wall time of the whole decision [ms]
    model_ms: float  # share spent on model evaluation / discretisation [ms]
    status: str = "ok"  # solver status
    fallback: bool = False  # a fallback torque replaced a failed solve
    iterations: int = 0  # QP iterations


class Policy(Protocol):
    name: str

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None: ...

    def act(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
        tau_prev: np.ndarray | None,
    ) -> PolicyStep:
        """Decide the torque at the current sample.

        Args:
            q, qd: measured state (nq,).
            q_ref, qd_ref, qdd_ref: reference at the horizon nodes ``t_k + i dt``, (N + 1, nq).
            tau_prev: torque actually applied over the previous period (mean), or None at k = 0.
        """
        ...

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Residual torque ``tau - tau_nom`` [N·m] its model predicts with the current context."""
        ...

    def set_true_payload(self, payload: Payload) -> None:
        """Only the oracle uses this: the payload actually attached."""
        ...


@dataclass(frozen=True)
class PolicyContext:
    """What a policy factory may need."""

    nominal: NominalModel
    dt: float
    horizon: int
    run_dir: Path | None = None
    options: dict[str, Any] | None = None


PolicyFactory = Callable[[PolicyContext], Policy]
_POLICIES: dict[str, PolicyFactory] = {}


def register_policy(name: str) -> Callable[[PolicyFactory], PolicyFactory]:
    def deco(fn: PolicyFactory) -> PolicyFactory:
        _POLICIES[name] = fn
        return fn

    return deco


def available_policies() -> list[str]:
    return sorted(_POLICIES)


def make_policy(name: str, context: PolicyContext) -> Policy:
    try:
        factory = _POLICIES[name]
    except KeyError:
        raise ConfigError(
            f"unknown controller {name!r}; available: {', '.join(available_policies())}"
        ) from None
    return factory(context)


class LQRPolicy:
    """The data-collection LQR as an evaluation baseline (nominal model, no MPC)."""

    name = "lqr"

    def __init__(self, context: PolicyContext) -> None:
        from cadelac.collect.lqr import ComputedTorqueLQR

        self._lqr = ComputedTorqueLQR(context.nominal, context.dt)
        self._nq = context.nominal.nq

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        pass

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
        tau = self._lqr(q, qd, q_ref[0], qd_ref[0], qdd_ref[0])
        ms = (time.perf_counter() - t0) * 1e3
        return PolicyStep(tau, ms, ms)

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return np.zeros(self._nq)

    def set_true_payload(self, payload: Payload) -> None:
        pass


register_policy("lqr")(LQRPolicy)
