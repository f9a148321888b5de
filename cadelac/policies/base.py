"""The controller interface both closed loops drive: evaluation in the simulator and deploy.

A :class:`Policy` is called once per control period with the measured state and the
reference over the horizon, returns the torque and its timing (:class:`PolicyStep`), and
can tell which residual torque ``tau - tau_nom`` [N·m] its internal model predicts (zero for
the nominal model), so that the residual-prediction error can be measured along the loop.

One subclass per controller (mink's one abstract base per family): each declares the
options it reads in :attr:`Policy.OPTIONS` and checks their values in
:meth:`Policy.check_options`, so every caller (``cadelac eval``, ``cadelac deploy``, Python)
refuses a bad option the same way, before anything is built (:mod:`cadelac.policies.registry`).
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np

from cadelac.errors import CadelacError, ConfigError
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


@dataclass(frozen=True)
class PolicyContext:
    """What a policy is built from.

    Attributes:
        nominal: the unloaded nominal model of the arm (the user's model of it).
        dt: control period [s] (the MPC's interval).
        horizon: MPC horizon N (reference nodes ``t + i dt``, i = 0..N).
        run_dir: trained run directory (learned policies).
        options: the policy's options, keys from its :attr:`Policy.OPTIONS`.
        checkpoint: the bytes of ``run_dir``'s best checkpoint file, when the caller has
            read them already (an executor shares them with every worker instead of each
            worker reading the file); the policy then loads the weights from these.
    """

    nominal: NominalModel
    dt: float
    horizon: int
    run_dir: Path | None = None
    options: dict[str, Any] | None = None
    checkpoint: bytes | None = None


class Policy(ABC):
    """A controller in closed loop: ``reset`` once per episode, ``act`` once per period.

    Subclasses set :attr:`name` and :attr:`OPTIONS`, take the :class:`PolicyContext` in
    their constructor, implement :meth:`act`, and override the other hooks where they differ
    from the defaults (no state to reset, no residual model, no use for the true payload,
    one warm-up call).
    """

    name: ClassVar[str] = ""
    OPTIONS: ClassVar[tuple[str, ...]] = ()
    """The option keys the policy reads from :attr:`PolicyContext.options`."""
    NEEDS_RUN: ClassVar[bool] = False
    """Whether it is built from a trained run (:attr:`PolicyContext.run_dir`)."""

    def __init__(self, context: PolicyContext) -> None:
        """Built by the registry from a :class:`PolicyContext` (options already checked)."""
        self.nominal = context.nominal

    @classmethod  # noqa: B027  (a default hook)
    def check_options(cls, options: Mapping[str, Any], *, dt: float, horizon: int) -> None:
        """Refuse option values the policy would fail on (keys are checked before, against
        :attr:`OPTIONS`). ``dt`` [s] and ``horizon`` are the loop's.

        Raises:
            ConfigError: one line naming the option and what is wrong.
        """

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:  # noqa: B027  (a default hook)
        """Forget the previous episode; the arm is at ``(q, qd)`` [rad], [rad/s]."""

    @abstractmethod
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
            q, qd: measured state (nq,) [rad], [rad/s].
            q_ref, qd_ref, qdd_ref: reference at the horizon nodes ``t_k + i dt``, (N + 1, nq).
            tau_prev: torque actually applied over the previous period (mean) [N·m], or None
                at k = 0.
        """

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Residual torque ``tau - tau_nom`` [N·m] its model predicts with the context of its
        last :meth:`act` (zero: the nominal model)."""
        return np.zeros(np.asarray(q).shape[-1])

    def context(self) -> np.ndarray | None:
        """The latent context its last :meth:`act` used, (nz,), or None for a policy
        without one (only the learned model has a context; evaluation logs it as ``z``)."""
        return None

    def set_true_payload(self, payload: Payload) -> None:  # noqa: B027  (a default hook)
        """The payload actually attached, told by the simulated evaluation (only the oracle
        and diagnoses may use it; see :meth:`uses_true_payload`)."""

    @classmethod  # noqa: B027  (a default hook)
    def check_run(cls, run_dir: Path, options: Mapping[str, Any]) -> None:
        """Refuse, before any work, a trained run (``NEEDS_RUN``) these options cannot use.

        Raises:
            ConfigError, RunDirError: one line naming what the run lacks.
        """

    @classmethod
    def uses_true_payload(cls, options: Mapping[str, Any]) -> bool:
        """Whether, with these options, the policy needs :meth:`set_true_payload` to do what
        it says. Only the simulated evaluation tells the payload; deploy refuses such a
        diagnosis rather than run it blind. (The oracle is exempt: an oracle never told the
        payload is the nominal MPC, which deploy's tests use.)"""
        return False

    @property
    def warmup_steps(self) -> int:
        """How many :meth:`act` calls at rest run every code path of the steady state once
        (a deploy warms the policy up so that its first real sample is not its slowest)."""
        return 1


def check_option_names(
    label: str, options: Mapping[str, Any], known: tuple[str, ...], flag: str = "--option"
) -> None:
    """Refuse option keys outside ``known`` with the list of valid ones.

    Raises:
        ConfigError: ``unknown --option 'foo' for nominal; valid: mpc``.
    """
    unknown = [k for k in options if k not in known]
    if unknown:
        raise ConfigError(
            f"unknown {flag} {', '.join(map(repr, unknown))} for {label}; "
            f"valid: {', '.join(known) if known else 'none (it takes no options)'}"
        )


T = TypeVar("T")


def settings_option(options: Mapping[str, Any] | None, key: str, base: T, example: str) -> T:
    """The frozen settings dataclass ``base`` with the fields of the option ``key`` (a
    mapping) replaced, e.g. ``-o rls.forgetting=0.99`` on top of ``RLSConfig()``.

    Raises:
        ConfigError: the option is not a mapping, names a field ``base`` lacks (the valid ones
            are listed) or a value its checks refuse.
    """
    over = dict(options or {}).get(key, {})
    if not isinstance(over, Mapping):
        raise ConfigError(f"--option {key} must be a mapping, e.g. {example}, got {over!r}")
    valid = [f.name for f in dataclasses.fields(base)]  # type: ignore[arg-type]
    unknown = [str(k) for k in over if k not in valid]
    if unknown:
        raise ConfigError(
            f"unknown --option {key} key {', '.join(map(repr, unknown))}; valid: {', '.join(valid)}"
        )
    try:
        return dataclasses.replace(base, **over)  # type: ignore[type-var]
    except CadelacError as exc:
        raise ConfigError(f"--option {key}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"--option {key}: invalid value ({exc})") from None
