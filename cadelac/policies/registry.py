"""The one registry of controllers, shared by ``cadelac eval`` and ``cadelac deploy``.

``register_policy("name")`` on a :class:`~cadelac.policies.base.Policy` subclass adds it;
:func:`make_policy` checks the options (:func:`check_policy_options`) and builds it.

The built-in policies (:data:`BUILTIN`) register themselves when their module is imported,
which the first lookup does: importing :mod:`cadelac.policies` (for the hardware law, say)
does not load the MPC and CasADi.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from cadelac.errors import ConfigError
from cadelac.policies.base import Policy, PolicyContext, check_option_names

P = TypeVar("P", bound=type[Policy])
_POLICIES: dict[str, type[Policy]] = {}

BUILTIN = (
    "cadelac.policies.nominal",
    "cadelac.policies.ekf",
    "cadelac.policies.oracle",
    "cadelac.policies.rls",
    "cadelac.policies.cadelac",
    "cadelac.policies.lqr",
)
"""Modules of the policies that ship with the package."""
_loaded = False


def _load_builtins() -> None:
    global _loaded
    if not _loaded:
        for module in BUILTIN:
            importlib.import_module(module)
        _loaded = True


def register_policy(name: str) -> Callable[[P], P]:
    """Class decorator: register a :class:`Policy` subclass under ``name``."""

    def deco(cls: P) -> P:
        if not (isinstance(cls, type) and issubclass(cls, Policy)):
            raise TypeError(f"register_policy({name!r}) needs a Policy subclass, got {cls!r}")
        _POLICIES[name] = cls
        return cls

    return deco


def available_policies() -> list[str]:
    _load_builtins()
    return sorted(_POLICIES)


def policy_class(name: str) -> type[Policy]:
    """The class registered as ``name``.

    Raises:
        ConfigError: an unknown name, with the registered ones.
    """
    _load_builtins()
    try:
        return _POLICIES[name]
    except KeyError:
        raise ConfigError(
            f"unknown controller {name!r}; available: {', '.join(available_policies())}"
        ) from None


def check_policy_options(
    name: str, options: Mapping[str, Any] | None, *, dt: float, horizon: int
) -> None:
    """Check the options of policy ``name``: keys against its ``OPTIONS``, then its values
    (:meth:`Policy.check_options`) for the loop's period ``dt`` [s] and ``horizon``.

    Raises:
        ConfigError: an unknown controller, an unknown key (with the valid ones) or a bad value.
    """
    cls = policy_class(name)
    opts = dict(options or {})
    check_option_names(name, opts, cls.OPTIONS)
    cls.check_options(opts, dt=dt, horizon=horizon)


def make_policy(name: str, context: PolicyContext) -> Policy:
    """Build the policy ``name`` from ``context`` once its options are checked.

    Raises:
        ConfigError: see :func:`check_policy_options`, and whatever the policy refuses.
    """
    check_policy_options(name, context.options, dt=context.dt, horizon=context.horizon)
    return policy_class(name)(context)
