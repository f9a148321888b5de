"""Writing episodes in the columnar layout of :mod:`cadelac.io.schema`.

:func:`write_file` writes checked episodes into one new HDF5 file (the dataset shards and
episode logs share it); :func:`write_log` is the public, atomic writer of ``eval`` and
``deploy`` logs. Collected datasets go through :class:`cadelac.io.builder.DatasetBuilder`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cadelac.errors import DatasetError
from cadelac.io.atomic import atomic_path, remove_stale_tmp, write_errors
from cadelac.io.episode import EpisodeRecord
from cadelac.io.hdf5 import h5_create
from cadelac.io.schema import ARRAY_DTYPE, REQUIRED_ARRAYS, TIME_DTYPE, DatasetAttrs
from cadelac.io.split import check_split, env_array


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot store {type(value)} as an attribute")


def episode_columns(episodes: Sequence[EpisodeRecord]) -> dict[str, np.ndarray]:
    """The per-episode table ``/episodes``: one row per episode, in the given order."""
    lengths = [ep.num_samples for ep in episodes]
    cols: dict[str, np.ndarray] = {
        "name": np.array([ep.name for ep in episodes], dtype=h5py.string_dtype()),
        "env_id": np.array([ep.env_id for ep in episodes], dtype=np.int64),
        "traj_id": np.array([ep.traj_id for ep in episodes], dtype=np.int64),
        "seed": np.array([ep.seed for ep in episodes], dtype=np.int64),
        "payload_mass": np.array([ep.payload_mass for ep in episodes], dtype=np.float64),
        "payload_com": np.stack([ep.payload_com for ep in episodes]).astype(np.float64),
        "q0": np.stack([ep.q0 for ep in episodes]).astype(np.float64),
        "offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "extra_attrs": np.array(
            [json.dumps(dict(ep.extra_attrs), default=_json_default) for ep in episodes],
            dtype=h5py.string_dtype(),
        ),
    }
    if episodes[0].coeff_a is not None:
        cols["coeff_a"] = np.stack(
            [ep.coeff_a for ep in episodes if ep.coeff_a is not None]
        ).astype(np.float64)
        cols["coeff_b"] = np.stack(
            [ep.coeff_b for ep in episodes if ep.coeff_b is not None]
        ).astype(np.float64)
    return cols


def check_episodes(episodes: Sequence[EpisodeRecord], attrs: DatasetAttrs, where: str) -> None:
    """Episodes that can share one file: same nq, extra arrays and coefficient shape."""
    if not episodes:
        raise DatasetError(f"{where}: no episodes to write")
    first = episodes[0]
    extras = {k: a.shape[1:] for k, a in first.extra_arrays.items()}
    coeff_shape = None if first.coeff_a is None else first.coeff_a.shape
    seen: set[str] = set()
    for ep in episodes:
        if ep.nq != attrs.nq:
            raise DatasetError(
                f"{where}: episode {ep.name} has nq = {ep.nq} columns but joint_names has "
                f"{attrs.nq} entries"
            )
        if attrs.kind == "dataset" and ep.coeff_a is None:
            raise DatasetError(f"{where}: episode {ep.name} lacks 'coeff_a'/'coeff_b'")
        shape = None if ep.coeff_a is None else ep.coeff_a.shape
        if shape != coeff_shape:
            raise DatasetError(
                f"{where}: episode {ep.name} has 'coeff_a' of shape {shape}, "
                f"episode {first.name} has {coeff_shape}"
            )
        mine = {k: a.shape[1:] for k, a in ep.extra_arrays.items()}
        if mine != extras:
            raise DatasetError(
                f"{where}: episode {ep.name} has extra arrays {mine}, episode {first.name} has "
                f"{extras}; all episodes of a file must hold the same arrays"
            )
        if ep.name in seen:
            raise DatasetError(f"{where}: episode {ep.name} appears twice")
        seen.add(ep.name)


def _ordered(episodes: Sequence[EpisodeRecord]) -> list[EpisodeRecord]:
    return sorted(episodes, key=lambda ep: (ep.env_id, ep.traj_id))


def write_root_attrs(f: h5py.File, attrs: DatasetAttrs) -> None:
    for key, value in attrs.to_h5_attrs().items():
        f.attrs[key] = value


def write_split(f: h5py.File, train_envs: np.ndarray, val_envs: np.ndarray) -> None:
    g = f.create_group("split")
    g.create_dataset("train_envs", data=train_envs.astype(np.int64))
    g.create_dataset("val_envs", data=val_envs.astype(np.int64))


def write_file(
    path: Path,
    attrs: DatasetAttrs,
    episodes: Sequence[EpisodeRecord],
    split: tuple[np.ndarray, np.ndarray] | None,
) -> None:
    """Write ``episodes`` (already checked) in the columnar layout of schema version 1.

    The file is complete, closed and fsync'ed on return. A disk error (e.g. ``ENOSPC``)
    raises ``OSError`` once HDF5 has closed the file (see
    :class:`~cadelac.io.hdf5.NoFailFile`); the caller removes ``path``.
    """
    episodes = _ordered(episodes)
    with h5_create(path) as (f, sink):
        write_root_attrs(f, attrs)
        table = f.create_group("episodes")
        for key, col in episode_columns(episodes).items():
            table.create_dataset(key, data=col)
        data = f.create_group("data")
        data.create_dataset("t", data=np.concatenate([ep.t for ep in episodes]).astype(TIME_DTYPE))
        # Contiguous and uncompressed: readers take whole columns, and lzf/gzip would cost
        # more time than the disk space they save on noisy float data.
        for name in (*REQUIRED_ARRAYS, *episodes[0].extra_arrays):
            if sink.failed:
                break  # the disk is full: the file is lost, do not buffer more of it
            values = np.concatenate([ep.array(name) for ep in episodes]).astype(ARRAY_DTYPE)
            data.create_dataset(name, data=values)
        if split is not None:
            write_split(f, *split)


def write_log(
    path: str | os.PathLike[str],
    file_attrs: DatasetAttrs,
    episodes: Sequence[EpisodeRecord],
    *,
    train_envs: Iterable[int] | None = None,
    val_envs: Iterable[int] | None = None,
    force: bool = False,
) -> Path:
    """Write an episode log (``kind`` ``"eval-log"``/``"deploy-log"``) atomically.

    The file is written under a temporary name and renamed onto ``path``, so readers never
    see a partial log. A split is optional for logs.

    Raises:
        DatasetError: ``kind == "dataset"`` (use :class:`DatasetBuilder`), ``path`` exists
            without ``force``, or inconsistent episodes.
    """
    p = Path(path)
    if file_attrs.kind == "dataset":
        raise DatasetError(f"{p}: write_log writes logs; build datasets with DatasetBuilder")
    if p.exists() and not force:
        raise DatasetError(f"{p} already exists; pass --force to overwrite it")
    check_episodes(episodes, file_attrs, str(p))
    split = None
    if (train_envs is None) != (val_envs is None):
        raise DatasetError(f"{p}: give both train_envs and val_envs, or neither")
    if train_envs is not None and val_envs is not None:
        split = (env_array(train_envs, "train_envs"), env_array(val_envs, "val_envs"))
        check_split(*split, {ep.env_id for ep in episodes}, str(p), exact=False)
    with write_errors(p, error=DatasetError):
        p.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_tmp(p.parent, p.name)
    with atomic_path(p, synced=True, error=DatasetError) as tmp:
        write_file(tmp, file_attrs, episodes, split)
    return p
