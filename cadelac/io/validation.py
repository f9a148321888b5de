"""Validation of a dataset or log file: structure from the metadata, values on request.

:func:`inspect_file` checks what the metadata say (attributes, the episode table, every
array's shape, the split) without reading bulk data, and returns the
:class:`DatasetIndex` a reader keeps; :func:`check_values` reads every sample once.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple, NoReturn

import h5py
import numpy as np

from cadelac.errors import DatasetError
from cadelac.io.hdf5 import h5_errors
from cadelac.io.schema import (
    COEFF_ATTRS,
    EPISODE_COLUMNS,
    REQUIRED_ARRAYS,
    DatasetAttrs,
    episode_name,
)
from cadelac.io.split import check_split

_CHECK_BLOCK_BYTES = 1 << 24
"""Bytes per block of :func:`check_values`: 16 MiB of one array at a time."""


class DatasetIndex(NamedTuple):
    """What validation learns from the metadata; :class:`Dataset` keeps it in memory."""

    attrs: DatasetAttrs
    columns: dict[str, np.ndarray]  # the /episodes table, names decoded to str
    names: tuple[str, ...]
    arrays: dict[str, tuple[int, ...]]  # /data member -> shape
    train_envs: np.ndarray | None
    val_envs: np.ndarray | None

    @property
    def offsets(self) -> np.ndarray:
        return self.columns["offsets"]

    @property
    def env_ids(self) -> np.ndarray:
        return self.columns["env_id"]


def inspect_file(f: h5py.File, path: Path, *, require_split: bool = True) -> DatasetIndex:
    """Check attributes, the episode table and array shapes (no bulk data is read).

    ``require_split=False`` accepts a collected dataset without ``/split`` (a shard).
    """
    where = str(path)
    attrs = DatasetAttrs.from_h5_attrs(f.attrs, where)
    nq = attrs.nq
    table = f.get("episodes")
    if not isinstance(table, h5py.Group):
        raise DatasetError(f"{where}: missing group '/episodes'")
    required_cols = EPISODE_COLUMNS + (COEFF_ATTRS if attrs.kind == "dataset" else ())
    missing = [k for k in required_cols if not isinstance(table.get(k), h5py.Dataset)]
    if missing:
        raise DatasetError(f"{where}: '/episodes' lacks column(s) {', '.join(missing)}")
    E = table["name"].shape[0] if table["name"].ndim == 1 else 0
    if E == 0:
        raise DatasetError(f"{where}: '/episodes' holds no episode")
    shapes: dict[str, tuple[int, ...]] = {
        "name": (E,),
        "env_id": (E,),
        "traj_id": (E,),
        "seed": (E,),
        "payload_mass": (E,),
        "payload_com": (E, 3),
        "q0": (E, nq),
        "offsets": (E + 1,),
        "extra_attrs": (E,),
    }
    if ("coeff_a" in table) != ("coeff_b" in table):
        raise DatasetError(f"{where}: '/episodes' must hold both coeff_a and coeff_b or neither")
    if "coeff_a" in table:
        K = table["coeff_a"].shape[1] if table["coeff_a"].ndim == 3 else 0
        shapes["coeff_a"] = shapes["coeff_b"] = (E, K, nq)
    for key, shape in shapes.items():
        if table[key].shape != shape:
            raise DatasetError(
                f"{where}: episode column '{key}' has shape {table[key].shape}, expected {shape} "
                f"(E = {E} episodes, nq = len(joint_names) = {nq})"
            )
    for key in ("name", "extra_attrs"):
        if h5py.check_string_dtype(table[key].dtype) is None:
            raise DatasetError(f"{where}: episode column '{key}' must hold strings")
    columns = {k: table[k][()] for k in shapes if k not in ("name", "extra_attrs")}
    names = tuple(str(n) for n in table["name"].asstr()[()])
    columns["extra_attrs"] = table["extra_attrs"].asstr()[()]
    offsets = columns["offsets"]
    if offsets[0] != 0 or np.any(np.diff(offsets) < 1):
        raise DatasetError(f"{where}: episode column 'offsets' must start at 0 and increase")
    keys = list(zip(columns["env_id"].tolist(), columns["traj_id"].tolist(), strict=True))
    for name, (env, traj) in zip(names, keys, strict=True):
        if name != episode_name(env, traj):
            raise DatasetError(f"{where}: episode '{name}' does not match env {env} traj {traj}")
    if len(set(names)) != E:
        raise DatasetError(f"{where}: episode names are not unique")
    if keys != sorted(keys):
        raise DatasetError(f"{where}: episodes are not ordered by (env_id, traj_id)")

    data = f.get("data")
    if not isinstance(data, h5py.Group):
        raise DatasetError(f"{where}: missing group '/data'")
    N = int(offsets[-1])
    arrays: dict[str, tuple[int, ...]] = {}
    for key in ("t", *REQUIRED_ARRAYS):
        if not isinstance(data.get(key), h5py.Dataset):
            raise DatasetError(f"{where}: missing array '/data/{key}'")
    for key in data:
        d = data[key]
        expected = (N,) if key == "t" else (N, nq) if key in REQUIRED_ARRAYS else None
        if not isinstance(d, h5py.Dataset) or d.dtype.kind != "f":
            raise DatasetError(f"{where}: '/data/{key}' must be a float array")
        if expected is not None and d.shape != expected:
            raise DatasetError(
                f"{where}: array '{key}' has shape {d.shape}, expected {expected} "
                f"(N = {N} samples, nq = len(joint_names) = {nq})"
            )
        if expected is None and (d.ndim not in (1, 2) or d.shape[0] != N):
            raise DatasetError(
                f"{where}: extra array '{key}' has shape {d.shape}, expected ({N},) or ({N}, k)"
            )
        arrays[key] = d.shape

    train = val = None
    split = f.get("split")
    if split is None:
        if attrs.kind == "dataset" and require_split:
            raise DatasetError(f"{where}: missing group '/split' (required for kind 'dataset')")
    else:
        if not isinstance(split, h5py.Group) or any(
            not isinstance(split.get(k), h5py.Dataset) for k in ("train_envs", "val_envs")
        ):
            raise DatasetError(f"{where}: '/split' must hold 'train_envs' and 'val_envs'")
        train = np.asarray(split["train_envs"][()], dtype=np.int64).reshape(-1)
        val = np.asarray(split["val_envs"][()], dtype=np.int64).reshape(-1)
        check_split(train, val, set(columns["env_id"].tolist()), where, exact=False)
    return DatasetIndex(attrs, columns, names, arrays, train, val)


def validate_dataset(path: str | os.PathLike[str], *, values: bool = False) -> DatasetAttrs:
    """Check that ``path`` is a readable cadelac dataset or log; return its attributes.

    Checks the HDF5 signature, the ``format`` marker, the schema version, the file
    attributes, the episode table, every array's shape (``nq == len(joint_names)``) and the
    split. Reads metadata and the small episode table only, so it is cheap on large files.
    ``values=True`` also reads every array once (:func:`check_values`): finite
    samples and strictly increasing ``t`` within each episode.

    Raises:
        DatasetError: naming the file and the offending field (and episode, for values).
    """
    p = precheck(path)
    with h5_errors(p), h5py.File(p, "r") as f:
        index = inspect_file(f, p)
        if values:
            check_values(f, index, p)
        return index.attrs


def precheck(path: str | os.PathLike[str]) -> Path:
    """The checks that come before HDF5 can open the file at all."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such dataset file")
    if not p.is_file():
        raise DatasetError(f"{p}: not a file")
    if not h5py.is_hdf5(p):
        raise DatasetError(f"{p}: not an HDF5 file")
    return p


def check_values(
    f: h5py.File, index: DatasetIndex, path: Path, fields: Sequence[str] | None = None
) -> None:
    """Refuse non-finite samples and time stamps that do not increase within an episode.

    Structural validation (:func:`validate_dataset`) reads metadata only; a NaN or inf
    in the data (a corrupted or hand-edited file, a diverged simulation) would otherwise
    reach training, where it poisons the normalisation statistics and crashes linear
    algebra. Every array of ``fields`` (default: all of ``/data``) is read once, in
    blocks of rows (bounded memory), and must be finite; ``t`` must also satisfy
    ``t[k+1] > t[k]`` for consecutive samples ``k, k+1`` of the same episode (the first
    sample of an episode is not compared with the last of the previous one). Only a
    failing block is searched for the first offending element. With ``fields=None`` the
    float columns of the episode table (payload mass and centre of mass, ``q0``, the
    Fourier coefficients; already in memory) must be finite too.

    Raises:
        DatasetError: naming the file, the array, the episode (name, env, traj), the
            sample and, for ``(N, k)`` arrays, the column.
    """
    _ValueCheck(f, index, path).run(fields)


class _ValueCheck:
    """The value pass of one opened file; every message names the file, array and episode."""

    def __init__(self, f: h5py.File, index: DatasetIndex, path: Path) -> None:
        self._file, self._index, self.path = f, index, path

    def _where(self, row: int) -> str:
        """``episode e003_t017 (env 3, traj 17), sample k`` for a global row of ``/data``."""
        offsets = self._index.offsets
        e = int(np.searchsorted(offsets, row, side="right")) - 1
        cols = self._index.columns
        return (
            f"episode {self._index.names[e]} (env {int(cols['env_id'][e])}, traj "
            f"{int(cols['traj_id'][e])}), sample {row - int(offsets[e])}"
        )

    def run(self, fields: Sequence[str] | None) -> None:
        """See :func:`check_values`."""
        keys = list(self._index.arrays) if fields is None else list(fields)
        unknown = [k for k in keys if k not in self._index.arrays]
        if unknown:
            raise DatasetError(f"{self.path}: no array(s) {', '.join(unknown)}")
        if fields is None:
            self._check_table()
        n = int(self._index.offsets[-1])
        starts = self._index.offsets[:-1]
        with h5_errors(self.path):
            data = self._file["data"]
            for key in keys:
                ds = data[key]
                width = int(np.prod(ds.shape[1:], dtype=np.int64))
                rows = max(1, _CHECK_BLOCK_BYTES // max(1, width * ds.dtype.itemsize))
                buf = np.empty((min(rows, n), *ds.shape[1:]), dtype=ds.dtype)
                previous: float | None = None  # last t of the block before
                for a in range(0, n, rows):
                    b = min(a + rows, n)
                    block = buf[: b - a]
                    ds.read_direct(block, source_sel=np.s_[a:b], dest_sel=np.s_[0 : b - a])
                    if not np.isfinite(block).all():
                        self._raise_non_finite(key, block, a)
                    if key == "t":
                        self._check_increasing(block, a, previous, starts)
                        previous = float(block[-1])

    def _check_table(self) -> None:
        cols = self._index.columns
        for key in ("payload_mass", "payload_com", "q0", *COEFF_ATTRS):
            if key not in cols:
                continue  # coefficients are optional in logs
            col = np.asarray(cols[key], dtype=np.float64)
            bad = ~np.isfinite(col.reshape(col.shape[0], -1)).all(axis=1)
            if bad.any():
                e = int(np.flatnonzero(bad)[0])
                raise DatasetError(
                    f"{self.path}: episode column '{key}' is not finite for episode "
                    f"{self._index.names[e]} (env {int(cols['env_id'][e])}, traj "
                    f"{int(cols['traj_id'][e])}); re-collect the data or drop that episode"
                )

    def _raise_non_finite(self, key: str, block: np.ndarray, a: int) -> NoReturn:
        bad = ~np.isfinite(block.reshape(block.shape[0], -1))
        r = int(np.flatnonzero(bad.any(axis=1))[0])
        col = int(np.flatnonzero(bad[r])[0])
        value = float(block.reshape(block.shape[0], -1)[r, col])
        what = "NaN" if np.isnan(value) else "+inf" if value > 0 else "-inf"
        column = f", column {col}" if block.ndim > 1 else ""
        raise DatasetError(
            f"{self.path}: array '{key}' holds {what} in "
            f"{self._where(a + r)}{column}; re-collect the data or drop that episode"
        )

    def _check_increasing(
        self, t: np.ndarray, a: int, previous: float | None, starts: np.ndarray
    ) -> None:
        # step[k] = t[a + k] - t[a + k - 1]; rows that start an episode are not compared.
        step = np.diff(t, prepend=np.nan if previous is None else previous)
        ok = step > 0.0
        first = starts[(starts >= a) & (starts < a + t.size)] - a
        ok[first] = True
        if not ok.all():
            k = int(np.flatnonzero(~ok)[0])
            before = float(previous) if k == 0 and previous is not None else float(t[k - 1])
            raise DatasetError(
                f"{self.path}: array 't' does not increase in {self._where(a + k)}: "
                f"{before!r} s, then {float(t[k])!r} s; re-collect the data or drop that "
                "episode"
            )
