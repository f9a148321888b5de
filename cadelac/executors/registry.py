"""Executors by name: :func:`register_executor` adds one, :func:`make_executor` builds one.

The built-in ones register on the registry's first lookup; ``ray`` imports Ray only when a
Ray executor is started, so ``import cadelac`` never needs it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, TypeVar

from cadelac.errors import ConfigError
from cadelac.executors.base import Executor

DEFAULT_EXECUTOR = "process"
"""What ``collect``, ``eval`` and ``benchmark`` run on unless told otherwise."""

_BUILTIN_MODULES = ("cadelac.executors.local", "cadelac.executors.ray_executor")
_EXECUTORS: dict[str, type[Executor]] = {}

E = TypeVar("E", bound=type[Executor])


def register_executor(name: str) -> Callable[[E], E]:
    """Class decorator: make an :class:`~cadelac.executors.base.Executor` available by name."""

    def deco(cls: E) -> E:
        _EXECUTORS[name] = cls
        return cls

    return deco


def _load_builtins() -> None:
    for module in _BUILTIN_MODULES:
        importlib.import_module(module)


def available_executors() -> list[str]:
    _load_builtins()
    return sorted(_EXECUTORS)


def executor_class(name: str) -> type[Executor]:
    _load_builtins()
    try:
        return _EXECUTORS[name]
    except KeyError:
        raise ConfigError(
            f"unknown executor {name!r}; available: {', '.join(available_executors())}"
        ) from None


def make_executor(
    name: str = DEFAULT_EXECUTOR,
    *,
    workers: int | None = None,
    retries: int | None = None,
    **options: Any,
) -> Executor:
    """Build (not start) the executor ``name``.

    Args:
        options: the executor's own settings (``ray``: ``address``). A setting the executor
            does not take is refused, so ``--ray-address`` with ``--executor process`` is an
            error rather than silently ignored.

    Raises:
        ConfigError: an unknown name, a setting it does not take, a bad value.
    """
    cls = executor_class(name)
    accepted = getattr(cls, "OPTIONS", ())
    given = {k: v for k, v in options.items() if v is not None}
    for key in given:
        if key not in accepted:
            users = [n for n, c in sorted(_EXECUTORS.items()) if key in getattr(c, "OPTIONS", ())]
            raise ConfigError(
                f"the {name} executor takes no {key} setting"
                + (f" (it is for --executor {' / '.join(users)})" if users else "")
            )
    kwargs: dict[str, Any] = {"workers": workers, **given}
    if retries is not None:
        kwargs["retries"] = retries
    return cls(**kwargs)
