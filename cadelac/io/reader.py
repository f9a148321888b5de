"""Reading a dataset or log: :func:`open_dataset` gives a validated, lazily read
:class:`Dataset`; :meth:`Dataset.load_arrays` concatenates fields over episodes for training.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from typing import Any, NamedTuple

import h5py
import numpy as np
from numpy.typing import DTypeLike

from cadelac.errors import DatasetError
from cadelac.io.episode import EpisodeRecord
from cadelac.io.hdf5 import h5_errors
from cadelac.io.schema import REQUIRED_ARRAYS, AttrValue, DatasetAttrs, SplitName
from cadelac.io.validation import check_values, inspect_file, precheck


class EpisodeArrays(NamedTuple):
    """Arrays of several episodes concatenated along time, with the episode boundaries.

    Attributes:
        arrays: field name -> array of shape (N, ...) (N = total samples).
        offsets: (E + 1,) int64; episode ``e`` occupies rows ``offsets[e]:offsets[e+1]``.
        episode_names: (E,) names in row order.
        env_ids: (E,) env of each episode.
    """

    arrays: dict[str, np.ndarray]
    offsets: np.ndarray
    episode_names: tuple[str, ...]
    env_ids: np.ndarray

    @property
    def num_samples(self) -> int:
        return int(self.offsets[-1])

    @property
    def episode_index(self) -> np.ndarray:
        """(N,) int64: the episode (position in ``episode_names``) of every row."""
        return np.repeat(np.arange(len(self.episode_names)), np.diff(self.offsets))

    def window_starts(self, length: int) -> np.ndarray:
        """Start rows ``s`` of every window ``s:s+length`` that lies inside one episode.

        Episodes shorter than ``length`` contribute no window.
        """
        if length < 1:
            raise ValueError(f"window length must be >= 1, got {length}")
        parts = [
            np.arange(a, b - length + 1, dtype=np.int64)
            for a, b in zip(self.offsets[:-1], self.offsets[1:], strict=True)
            if b - a >= length
        ]
        return np.concatenate(parts) if parts else np.empty(0, dtype=np.int64)


def _restore_attr(value: Any) -> AttrValue:
    # JSON turns arrays into lists; give them back as numpy arrays.
    return np.asarray(value) if isinstance(value, list) else value  # type: ignore[no-any-return]


class Dataset:
    """A validated dataset or log opened read-only; arrays are read lazily on demand.

    Use as a context manager (``with open_dataset(path) as ds:``) or call :meth:`close`.
    Arrays come back as float32 (``dtype=np.float64`` to widen them), ``t`` as float64.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = precheck(path)
        with h5_errors(self.path):
            self._file = h5py.File(self.path, "r")
            try:
                self._index = inspect_file(self._file, self.path)
            except BaseException:
                self._file.close()
                raise
        self._position = {name: i for i, name in enumerate(self._index.names)}

    # -- lifecycle
    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- metadata
    @property
    def attrs(self) -> DatasetAttrs:
        return self._index.attrs

    @property
    def episode_names(self) -> tuple[str, ...]:
        """All episode names, ordered by (env_id, traj_id)."""
        return self._index.names

    @property
    def array_names(self) -> tuple[str, ...]:
        """Names of the per-sample arrays: ``t``, :data:`REQUIRED_ARRAYS` and any extras."""
        return tuple(self._index.arrays)

    @property
    def env_ids(self) -> np.ndarray:
        """Sorted unique env ids present in the file."""
        return np.unique(self._index.env_ids)

    @property
    def has_split(self) -> bool:
        return self._index.train_envs is not None

    @property
    def train_envs(self) -> np.ndarray:
        return self._split_envs("train")

    @property
    def val_envs(self) -> np.ndarray:
        return self._split_envs("val")

    @property
    def num_samples(self) -> int:
        """Total number of samples over all episodes."""
        return int(self._index.offsets[-1])

    def _split_envs(self, split: SplitName) -> np.ndarray:
        ids = self._index.train_envs if split == "train" else self._index.val_envs
        if ids is None:
            raise DatasetError(f"{self.path}: has no '/split' (kind '{self.attrs.kind}')")
        return ids.copy()

    def _selection(self, split: SplitName | None) -> np.ndarray:
        """Positions (in ``episode_names``) of the episodes of ``split``."""
        if split is None:
            return np.arange(len(self._index.names))
        if split not in ("train", "val"):
            raise DatasetError(f"split must be 'train', 'val' or None, got {split!r}")
        return np.flatnonzero(np.isin(self._index.env_ids, self._split_envs(split)))

    def episode_names_in(self, split: SplitName | None = None) -> tuple[str, ...]:
        """Names of the episodes whose env is in ``split`` (all for ``None``)."""
        return tuple(self._index.names[i] for i in self._selection(split))

    def episode_payloads(self, split: SplitName | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Each episode's payload mass (E,) [kg] and CoM (E, 3) [m, EE frame] of ``split``,
        in :meth:`load_arrays` order, from the index (no sample is read)."""
        sel = self._selection(split)
        cols = self._index.columns
        mass = np.asarray(cols["payload_mass"], dtype=np.float64)[sel]
        com = np.asarray(cols["payload_com"], dtype=np.float64).reshape(-1, 3)[sel]
        return mass, com

    # -- data
    def episode(self, name: str, *, dtype: DTypeLike = np.float32) -> EpisodeRecord:
        """Read one whole episode (``t`` as float64, the other arrays as ``dtype``)."""
        i = self._position.get(name)
        if i is None:
            raise DatasetError(f"{self.path}: no episode '{name}'")
        cols = self._index.columns
        a, b = int(cols["offsets"][i]), int(cols["offsets"][i + 1])
        with h5_errors(self.path):
            data = self._file["data"]
            arrays = {k: data[k][a:b] for k in self._index.arrays}
        t = arrays.pop("t").astype(np.float64, copy=False)
        required = {k: arrays.pop(k).astype(dtype, copy=False) for k in REQUIRED_ARRAYS}
        try:
            stored = json.loads(str(cols["extra_attrs"][i]))
        except ValueError as e:
            raise DatasetError(f"{self.path}: episode '{name}': extra_attrs is not JSON") from e
        extra_attrs = {k: _restore_attr(v) for k, v in dict(stored).items()}
        try:
            return EpisodeRecord(
                env_id=int(cols["env_id"][i]),
                traj_id=int(cols["traj_id"][i]),
                payload_mass=float(cols["payload_mass"][i]),
                payload_com=cols["payload_com"][i],
                seed=int(cols["seed"][i]),
                q0=cols["q0"][i],
                t=t,
                coeff_a=cols["coeff_a"][i] if "coeff_a" in cols else None,
                coeff_b=cols["coeff_b"][i] if "coeff_b" in cols else None,
                extra_arrays={k: v.astype(dtype, copy=False) for k, v in arrays.items()},
                extra_attrs=extra_attrs,
                **required,
            )
        except DatasetError as e:
            raise DatasetError(f"{self.path}: episode '{name}': {e}") from e

    def episodes(
        self, split: SplitName | None = None, *, dtype: DTypeLike = np.float32
    ) -> Iterator[EpisodeRecord]:
        """Iterate over the episodes of ``split`` (all for ``None``), one read at a time."""
        for name in self.episode_names_in(split):
            yield self.episode(name, dtype=dtype)

    def check_values(self, fields: Sequence[str] | None = None) -> None:
        """Refuse non-finite samples and time stamps that do not increase within an episode.

        See :func:`cadelac.io.validation.check_values` (every array of ``fields``, default
        all, is read once in blocks).

        Raises:
            DatasetError: naming the file, the array, the episode, the sample and column.
        """
        check_values(self._file, self._index, self.path, fields)

    def load_arrays(
        self,
        fields: Sequence[str],
        split: SplitName | None = None,
        *,
        dtype: DTypeLike = np.float32,
    ) -> EpisodeArrays:
        """Concatenate ``fields`` over the episodes of ``split`` into (N, ...) arrays.

        ``t`` stays float64; other fields are cast to ``dtype``. Use ``offsets`` (or
        :meth:`EpisodeArrays.window_starts`) so that history windows never cross episodes.
        """
        unknown = [k for k in fields if k not in self._index.arrays]
        if unknown:
            raise DatasetError(
                f"{self.path}: no array(s) {', '.join(unknown)}; it holds {list(self.array_names)}"
            )
        if len(set(fields)) != len(fields):
            raise DatasetError(f"load_arrays: duplicate field in {list(fields)}")
        sel = self._selection(split)
        starts = self._index.offsets[sel]
        stops = self._index.offsets[sel + 1]
        offsets = np.concatenate([[0], np.cumsum(stops - starts)]).astype(np.int64)
        # Read whole columns when every episode is selected; otherwise read runs of
        # consecutive episodes (a split is a set of envs, i.e. contiguous blocks of rows).
        breaks = np.flatnonzero(starts[1:] != stops[:-1]) + 1
        runs = np.split(np.arange(sel.size), breaks) if sel.size else []
        out: dict[str, np.ndarray] = {}
        with h5_errors(self.path):
            data = self._file["data"]
            for key in fields:
                ds = data[key]
                buf = np.empty(
                    (int(offsets[-1]), *ds.shape[1:]), dtype=np.float64 if key == "t" else dtype
                )
                for run in runs:
                    src = np.s_[int(starts[run[0]]) : int(stops[run[-1]])]
                    dst = np.s_[int(offsets[run[0]]) : int(offsets[run[-1] + 1])]
                    # read_direct converts to the buffer's dtype inside HDF5, with no copy.
                    ds.read_direct(buf, source_sel=src, dest_sel=dst)
                out[key] = buf
        names = tuple(self._index.names[i] for i in sel)
        return EpisodeArrays(out, offsets, names, self._index.env_ids[sel].copy())


def open_dataset(path: str | os.PathLike[str]) -> Dataset:
    """Validate and open a dataset or log for reading (a context manager)."""
    return Dataset(path)
