"""Typed configuration: plain mappings (YAML files, ``--set key=value``) to frozen dataclasses.

Every setting a user can give reaches the library as a field of a frozen dataclass, and every
such dataclass calls :func:`check_fields` first thing in ``__post_init__``. It checks each
field against its annotation and its declared range, whether the value came from a flag, a
``--config`` file, ``--set`` or Python code:

* ``float``: a real number (or a numeric string, since YAML 1.1 reads ``5e-4`` as a string),
  finite: NaN and ±inf are refused by name, because every ``x < lo`` test is false for NaN and
  a NaN limit silently disarms the guard that compares against it;
* ``int``: an integer (an integral float such as ``2.0`` is accepted, ``1.5`` is not); ``bool``
  is never taken for a number;
* ``bool``: ``true``/``false`` only (a string such as ``"no"`` is refused, not reinterpreted);
* ``str``, ``Literal[...]``, ``tuple[X, ...]``, fixed tuples, ``X | None`` and nested
  dataclasses, recursively;
* the range in the field's metadata (:func:`bounded`), for scalars and each tuple element.

Values are normalised in place (``list`` → ``tuple``, numpy scalars → Python numbers) so a
config compares and serialises the same however it was built.

:func:`from_mapping` builds a dataclass from nested plain data and refuses unknown keys with
the list of valid ones; :func:`parse_sets` turns ``section.key=value`` strings into such a
mapping. Errors are :class:`~cadelac.errors.ConfigError` (one line, exit code 2 in the CLI).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

import numpy as np
import yaml

from cadelac.errors import ConfigError

T = TypeVar("T")

_BOUND_KEY = "cadelac.bound"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


@dataclass(frozen=True)
class Bound:
    """An interval ``lo <(=) x <(=) hi``; ``None`` leaves a side open."""

    lo: float | None = None
    hi: float | None = None
    lo_strict: bool = False
    hi_strict: bool = False

    def contains(self, x: float) -> bool:
        if self.lo is not None and (x <= self.lo if self.lo_strict else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.hi_strict else x > self.hi))

    def describe(self) -> str:
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_strict else '>='} {_num(self.lo)}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_strict else '<='} {_num(self.hi)}")
        return " and ".join(parts)


def bounded(
    default: Any = dataclasses.MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field whose value (or each element of a tuple value) must lie in a range.

    ``ge``/``gt`` and ``le``/``lt`` are the inclusive/strict lower and upper bounds.
    """
    if (ge is not None and gt is not None) or (le is not None and lt is not None):
        raise TypeError("give at most one lower and one upper bound")
    bound = Bound(
        lo=ge if ge is not None else gt,
        hi=le if le is not None else lt,
        lo_strict=gt is not None,
        hi_strict=lt is not None,
    )
    metadata = {_BOUND_KEY: bound}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _describe(value: Any) -> str:
    return repr(value) if not isinstance(value, float) else f"{value:g}"


def _number(value: Any, name: str, want: str) -> float:
    """A real number from ``value`` (numeric strings too), refusing bools, NaN and inf."""
    if isinstance(value, bool | np.bool_):
        raise ConfigError(f"{name} must be {want}, got the boolean {value}")
    if isinstance(value, str):
        try:
            x = float(value.strip())
        except ValueError:
            raise ConfigError(f"{name} must be {want}, got the text {value!r}") from None
    elif isinstance(value, numbers.Real):
        x = float(value)
    else:
        raise ConfigError(f"{name} must be {want}, got {type(value).__name__} {value!r}")
    if math.isnan(x):
        raise ConfigError(f"{name} must be {want}, got NaN")
    if math.isinf(x):
        raise ConfigError(f"{name} must be {want}, got {'inf' if x > 0 else '-inf'}")
    return x


def coerce(value: Any, tp: Any, name: str) -> Any:
    """``value`` checked against the annotation ``tp`` and normalised (see the module doc)."""
    if tp is Any or tp is object:
        return value
    origin = get_origin(tp)
    if origin is Union or origin is types.UnionType:
        args = get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise ConfigError(f"{name} must be set, got null")
        errors: list[ConfigError] = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return coerce(value, arg, name)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0]
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices or isinstance(value, bool) != isinstance(choices[0], bool):
            raise ConfigError(
                f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}"
            )
        return value
    if tp is bool:
        if isinstance(value, bool | np.bool_):
            return bool(value)
        raise ConfigError(f"{name} must be true or false, got {value!r}")
    if tp is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_):
            return int(value)  # exact, also beyond 2**53 (seeds)
        x = _number(value, name, "an integer")
        if not x.is_integer():
            raise ConfigError(f"{name} must be an integer, got {_describe(value)}")
        return int(x)
    if tp is float:
        return _number(value, name, "a finite number")
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be text, got {type(value).__name__} {value!r}")
        return value
    if origin is tuple:
        if isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable | np.ndarray):
            raise ConfigError(f"{name} must be a list, got {type(value).__name__} {value!r}")
        items = list(value)
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{name}[{i}]") for i, v in enumerate(items))
        if len(items) != len(args):
            raise ConfigError(f"{name} must have {len(args)} entries, got {len(items)}")
        return tuple(
            coerce(v, a, f"{name}[{i}]") for i, (v, a) in enumerate(zip(items, args, strict=True))
        )
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name} must be a mapping, got {type(value).__name__}")
        return dict(value)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            return from_mapping(tp, value, name)
        raise ConfigError(f"{name} must be a mapping of {tp.__name__} keys, got {value!r}")
    return value  # arrays and other runtime types: checked by their own code


def _in_range(value: Any, bound: Bound, name: str) -> None:
    values = value if isinstance(value, tuple) else (value,)
    for i, v in enumerate(values):
        if isinstance(v, numbers.Real) and not bound.contains(float(v)):
            where = f"{name}[{i}]" if isinstance(value, tuple) else name
            raise ConfigError(f"{where} must be {bound.describe()}, got {_describe(v)}")


def check_fields(obj: Any) -> None:
    """Check and normalise every field of the dataclass instance ``obj`` (call it first in
    ``__post_init__``).

    Raises:
        ConfigError: a value of the wrong type, non-finite, or outside its declared range.
    """
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        new = coerce(value, hints.get(f.name, Any), f.name)
        bound = f.metadata.get(_BOUND_KEY)
        if bound is not None and new is not None:
            _in_range(new, bound, f.name)
        if new is not value:
            object.__setattr__(obj, f.name, new)


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def from_mapping(cls: type[T], data: Any, where: str = "") -> T:
    """Build the frozen dataclass ``cls`` from nested plain data; unknown keys are refused.

    Args:
        where: dotted path of ``data`` in the whole config, for the messages
            (``"collect.sim"``).

    Raises:
        ConfigError: not a mapping, unknown keys (listing the valid ones), invalid values.
    """
    label = where or cls.__name__
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{label} must be a mapping of keys, got {type(data).__name__}")
    assert dataclasses.is_dataclass(cls)
    known = field_names(cls)
    unknown = [str(k) for k in data if k not in known]
    if unknown:
        raise ConfigError(
            f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} in "
            f"{label}; valid: {', '.join(known)}"
        )
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        # Checked here (nested dataclasses built here too), so errors carry the whole path.
        path = f"{where}.{key}" if where else key
        kwargs[key] = coerce(value, hints[key], path)
        bound = fields[key].metadata.get(_BOUND_KEY)
        if bound is not None and kwargs[key] is not None:
            _in_range(kwargs[key], bound, path)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}" if where else str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid {label} config: {exc}") from None


def to_plain(obj: Any) -> Any:
    """A dataclass (or nested containers of them) as YAML/JSON-ready plain data."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive update of nested mappings: ``over`` wins, sub-mappings are merged."""
    out = dict(base)
    for k, v in over.items():
        old = out.get(k)
        out[k] = merge(old, v) if isinstance(v, Mapping) and isinstance(old, Mapping) else v
    return out


class StrictYAMLLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with YAML 1.2's plain scalars: only ``true``/``false`` are booleans
    (YAML 1.1 also reads ``yes``, ``no``, ``on``, ``off`` as booleans, so ``--set x=no`` or
    ``country: NO`` would silently turn into ``False``), and ``1e-3`` is a number (YAML 1.1
    wants ``1.0e-3``)."""


StrictYAMLLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
StrictYAMLLoader.add_implicit_resolver(
    "tag:yaml.org,2002:bool",
    re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"),
    list("tTfF"),
)
StrictYAMLLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def yaml_problem(exc: yaml.YAMLError) -> str:
    """One line out of a YAML error (its default text spans several, with a snippet)."""
    if isinstance(exc, yaml.MarkedYAMLError):
        what = exc.problem or exc.context or type(exc).__name__
        mark = exc.problem_mark or exc.context_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        return f"{what}{where}"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def load_yaml(text: str) -> Any:
    """Parse YAML text safely (no tags that build objects) with :class:`StrictYAMLLoader`."""
    return yaml.load(text, Loader=StrictYAMLLoader)


def parse_value(raw: str, name: str) -> Any:
    """A ``--set``/``--mpc`` value as a YAML scalar or list (``2``, ``0.5``, ``[1, 2]``)."""
    try:
        return load_yaml(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{name}: cannot read the value {raw!r} ({yaml_problem(exc)})") from None


def parse_sets(items: Iterable[str], flag: str = "--set") -> dict[str, Any]:
    """``["sim.physics_dt=0.001", "envs=3"]`` → ``{"sim": {"physics_dt": 0.001}, "envs": 3}``.

    Raises:
        ConfigError: an item without ``=``, an empty key, or a malformed value.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        parts = [p.strip().replace("-", "_") for p in key.split(".")]
        if not sep or not key or not all(parts):
            raise ConfigError(f"{flag} expects KEY=VALUE (KEY may be dotted), got {item!r}")
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{flag} {key}: {p!r} is set both as a value and a section")
            node = nxt
        node[parts[-1]] = parse_value(raw, f"{flag} {key}")
    return out
