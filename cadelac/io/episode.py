"""One episode in memory, checked on construction: :class:`EpisodeRecord`.

What each field means (and its unit) is listed on the class; how it is laid out on disk is
:mod:`cadelac.io.schema`. Records built from a closed loop's samples come from
:mod:`cadelac.closed_loop.records`; records read from a file from :mod:`cadelac.io.reader`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadelac.errors import DatasetError
from cadelac.io.hdf5 import py_value
from cadelac.io.schema import (
    COEFF_ATTRS,
    REQUIRED_ARRAYS,
    REQUIRED_EPISODE_ATTRS,
    AttrValue,
    episode_name,
)

_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
"""Names of extra arrays and attributes: identifiers, so they are valid HDF5 and JSON keys."""


def _float_array(value: Any, name: str) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype not in (np.float32, np.float64):
        if a.dtype.kind not in "iuf":
            raise DatasetError(f"field '{name}' must be numeric, got dtype {a.dtype}")
        a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise DatasetError(f"field '{name}' holds non-finite values (NaN or inf)")
    return a


def _check_attr_value(name: str, value: Any) -> AttrValue:
    if isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, np.generic):
        return py_value(value)  # type: ignore[no-any-return]
    if isinstance(value, np.ndarray | list | tuple):
        a = np.asarray(value)
        if a.dtype.kind not in "biuf":
            raise DatasetError(f"extra attribute '{name}' must be numeric, got dtype {a.dtype}")
        return a
    raise DatasetError(
        f"extra attribute '{name}' must be a scalar, string or numeric array, got {type(value)}"
    )


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """One episode: time stamps, ``(T, nq)`` arrays and the attributes that generated them.

    Construction checks shapes, finiteness and that ``t`` is strictly increasing, and raises
    :class:`DatasetError` naming the offending field. Arrays keep their float dtype in
    memory; on disk ``t`` is float64 and all other arrays float32.

    Attributes:
        env_id: environment (payload) index; 0 is the unloaded arm by convention.
        traj_id: trajectory index within the environment.
        payload_mass: payload mass [kg].
        payload_com: payload centre of mass, shape (3,) [m, end-effector frame].
        seed: seed of this episode's random draws.
        q0: initial configuration, shape (nq,) [rad].
        t: time stamps, shape (T,) [s], strictly increasing.
        q, qd, qdd, qdd_true, tau, tau_nom, tau_res, q_ref, qd_ref, qdd_ref: shape (T, nq),
            units [rad], [rad/s], [rad/s²], [N·m] as listed in :data:`REQUIRED_ARRAYS`.
        coeff_a, coeff_b: Fourier coefficients of the excitation reference, shape (K, nq)
            (K = 5 harmonics by default); required for collected datasets, optional in logs.
        extra_arrays: further arrays of shape (T,) or (T, k), e.g. ``tau_pred``, ``ee_pos``.
        extra_attrs: further attributes (scalar, string or numeric array), e.g. payload events.
    """

    env_id: int
    traj_id: int
    payload_mass: float
    payload_com: np.ndarray
    seed: int
    q0: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qdd_true: np.ndarray
    tau: np.ndarray
    tau_nom: np.ndarray
    tau_res: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    coeff_a: np.ndarray | None = None
    coeff_b: np.ndarray | None = None
    extra_arrays: Mapping[str, np.ndarray] = field(default_factory=dict)
    extra_attrs: Mapping[str, AttrValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("env_id", "traj_id", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                raise DatasetError(f"field '{name}' must be an integer >= 0, got {v!r}")
            set_(self, name, int(v))
        mass = float(self.payload_mass)
        if not np.isfinite(mass) or mass < 0.0:
            raise DatasetError(f"field 'payload_mass' must be finite and >= 0 kg, got {mass}")
        set_(self, "payload_mass", mass)
        com = _float_array(self.payload_com, "payload_com").astype(np.float64)
        if com.shape != (3,):
            raise DatasetError(f"field 'payload_com' must have shape (3,), got {com.shape}")
        set_(self, "payload_com", com)

        t = _float_array(self.t, "t")
        if t.ndim != 1 or t.size == 0:
            raise DatasetError(f"field 't' must have shape (T,) with T >= 1, got {t.shape}")
        if t.size > 1 and not np.all(np.diff(t) > 0.0):
            raise DatasetError("field 't' must be strictly increasing")
        set_(self, "t", t)
        T = t.size
        q = np.asarray(self.q)
        if q.ndim != 2 or q.shape[1] == 0:
            raise DatasetError(f"field 'q' must have shape (T, nq), got {q.shape}")
        nq = q.shape[1]
        for name in REQUIRED_ARRAYS:
            a = _float_array(getattr(self, name), name)
            if a.shape != (T, nq):
                raise DatasetError(f"field '{name}' has shape {a.shape}, expected ({T}, {nq})")
            set_(self, name, a)
        q0 = _float_array(self.q0, "q0").astype(np.float64)
        if q0.shape != (nq,):
            raise DatasetError(f"field 'q0' has shape {q0.shape}, expected ({nq},)")
        set_(self, "q0", q0)

        if (self.coeff_a is None) != (self.coeff_b is None):
            raise DatasetError("fields 'coeff_a' and 'coeff_b' must be given together")
        if self.coeff_a is not None and self.coeff_b is not None:
            ca = _float_array(self.coeff_a, "coeff_a").astype(np.float64)
            cb = _float_array(self.coeff_b, "coeff_b").astype(np.float64)
            for name, c in (("coeff_a", ca), ("coeff_b", cb)):
                if c.ndim != 2 or c.shape[1] != nq or c.shape[0] == 0:
                    raise DatasetError(f"field '{name}' has shape {c.shape}, expected (K, {nq})")
            if ca.shape != cb.shape:
                raise DatasetError(
                    f"fields 'coeff_a' {ca.shape} and 'coeff_b' {cb.shape} differ in shape"
                )
            set_(self, "coeff_a", ca)
            set_(self, "coeff_b", cb)

        reserved = {"t", *REQUIRED_ARRAYS}
        extras: dict[str, np.ndarray] = {}
        for name, arr in self.extra_arrays.items():
            if not _IDENT_RE.match(name) or name in reserved:
                raise DatasetError(f"extra array name '{name}' is invalid or reserved")
            a = _float_array(arr, name)
            if a.ndim not in (1, 2) or a.shape[0] != T:
                raise DatasetError(
                    f"extra array '{name}' has shape {a.shape}, expected ({T},) or ({T}, k)"
                )
            extras[name] = a
        set_(self, "extra_arrays", extras)
        reserved_attrs = {*REQUIRED_EPISODE_ATTRS, *COEFF_ATTRS}
        attrs: dict[str, AttrValue] = {}
        for name, value in self.extra_attrs.items():
            if not _IDENT_RE.match(name) or name in reserved_attrs:
                raise DatasetError(f"extra attribute name '{name}' is invalid or reserved")
            attrs[name] = _check_attr_value(name, value)
        set_(self, "extra_attrs", attrs)

    @property
    def name(self) -> str:
        """Group name in ``/episodes``, e.g. ``e003_t017``."""
        return episode_name(self.env_id, self.traj_id)

    @property
    def nq(self) -> int:
        return int(self.q.shape[1])

    @property
    def num_samples(self) -> int:
        """Number of samples T."""
        return int(self.t.shape[0])

    def array(self, name: str) -> np.ndarray:
        """The array ``name``: ``t``, a required array or an extra one."""
        if name == "t" or name in REQUIRED_ARRAYS:
            return getattr(self, name)  # type: ignore[no-any-return]
        if name in self.extra_arrays:
            return self.extra_arrays[name]
        raise DatasetError(f"episode {self.name} has no array '{name}'")
