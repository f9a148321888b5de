"""Collected datasets, written as per-environment shards and merged atomically.

An interrupted collection never leaves a half-written file under the final name and can be
resumed: each finished environment is one shard file in ``<final>.partial/``, and only the
merge at the end creates ``<final>`` (see :class:`DatasetBuilder`).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cadelac.errors import DatasetError
from cadelac.io.atomic import atomic_path, remove_stale_tmp, write_errors
from cadelac.io.episode import EpisodeRecord
from cadelac.io.hdf5 import h5_create, h5_errors, py_value
from cadelac.io.schema import ARRAY_DTYPE, TIME_DTYPE, DatasetAttrs
from cadelac.io.split import check_split, env_array
from cadelac.io.validation import DatasetIndex, inspect_file, validate_dataset
from cadelac.io.writer import check_episodes, write_file, write_root_attrs, write_split

_SHARD_RE = re.compile(r"^env_(\d{4,})\.h5$")
"""A finished shard; temporary files (``env_0003.h5.tmp-PID``) do not match."""

_RESUME_KEYS: tuple[str, ...] = (
    "schema_version",
    "robot",
    "dt",
    "joint_names",
    "config",
    "seed",
    "kind",
)
"""Attributes that must agree between an interrupted collection and the one resuming it."""

_RESUME_HINT = "free some space and rerun with --resume (finished environments are kept)"
"""How to go on after a dataset write failed: the finished shards stay."""


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.0f} kB"


class DatasetBuilder:
    """Writes a collected dataset as per-environment shards, then merges them atomically.

    Layout while collecting::

        <final>.partial/meta.json             file attributes of the run (checked on resume)
        <final>.partial/env_0003.h5           one finished shard per environment
        <final>.partial/env_0004.h5.tmp-PID   a shard being written (ignored)

    Shards have the layout of a dataset without ``/split``. :meth:`finalize` concatenates
    them into ``<final>.tmp``, renames that onto ``<final>`` and removes the shard directory;
    until then nothing exists under the final name. :meth:`write_env` is safe to call from
    several processes for distinct env ids (build the builder once in the parent; it pickles
    as plain paths and attributes).

    Args:
        final_path: path of the finished dataset.
        file_attrs: file attributes; ``kind`` must be ``"dataset"``.
        force: overwrite an existing final file (at :meth:`finalize`) and discard an
            existing shard directory.
        resume: keep the shards of an interrupted collection with the same attributes.

    Raises:
        DatasetError: the final file exists without ``force``; a shard directory exists
            without ``resume``/``force``; on resume, the stored attributes differ.
    """

    def __init__(
        self,
        final_path: str | os.PathLike[str],
        file_attrs: DatasetAttrs,
        *,
        force: bool = False,
        resume: bool = False,
    ) -> None:
        self.final_path = Path(final_path)
        self.partial_dir = self.final_path.with_name(self.final_path.name + ".partial")
        self.attrs = file_attrs
        if file_attrs.kind != "dataset":
            raise DatasetError(f"DatasetBuilder writes kind 'dataset', got '{file_attrs.kind}'")
        if self.final_path.exists() and not force:
            raise DatasetError(f"{self.final_path} already exists; pass --force to overwrite it")
        # A merge killed mid-way (SIGKILL, power cut) leaves its temporary file behind.
        remove_stale_tmp(self.final_path.parent, self.final_path.name)
        meta = self.partial_dir / "meta.json"
        if self.partial_dir.exists():
            if resume and not force:
                self._check_resume(meta)
                return
            if not force:
                raise DatasetError(
                    f"an interrupted collection exists at {self.partial_dir}; pass --resume to "
                    f"continue it or --force to discard it"
                )
            self._discard_partial()
        with write_errors(meta, error=DatasetError):
            self.partial_dir.mkdir(parents=True)
        with atomic_path(meta, error=DatasetError) as tmp:
            tmp.write_text(json.dumps(file_attrs.to_json_dict(), indent=2, sort_keys=True))

    def _discard_partial(self) -> None:
        # Refuse to delete a directory that this builder did not create.
        foreign = [
            p.name
            for p in self.partial_dir.iterdir()
            if p.name != "meta.json" and not p.name.startswith("env_")
        ]
        if foreign:
            raise DatasetError(
                f"{self.partial_dir} holds files that are not shards ({', '.join(foreign)}); "
                "remove it by hand"
            )
        shutil.rmtree(self.partial_dir)

    def _check_resume(self, meta: Path) -> None:
        try:
            stored = json.loads(meta.read_text())
        except (OSError, ValueError) as e:
            raise DatasetError(
                f"cannot resume {self.partial_dir}: unreadable meta.json ({e}); pass --force "
                "to start over"
            ) from e
        new = self.attrs.to_json_dict()
        differ = [k for k in _RESUME_KEYS if stored.get(k) != new[k]]
        if differ:
            if "config" in differ:
                keys = _diff_keys(stored.get("config"), new["config"]) or [""]
                detail = ", ".join(k or "<root>" for k in keys)
                differ[differ.index("config")] = f"config ({detail})"
            raise DatasetError(
                f"cannot resume {self.partial_dir}: it was started with different settings "
                f"({'; '.join(differ)}); rerun with the same config or pass --force to start over"
            )
        # The final file keeps the time at which the collection began.
        self.attrs = replace(self.attrs, created=str(stored.get("created", self.attrs.created)))
        # Shards of a writer that was killed cannot be finished; drop them.
        remove_stale_tmp(self.partial_dir)

    def _shard_path(self, env_id: int) -> Path:
        return self.partial_dir / f"env_{env_id:04d}.h5"

    def completed_envs(self) -> set[int]:
        """Env ids whose shard is complete (temporary files are ignored)."""
        if not self.partial_dir.is_dir():
            return set()
        done = set()
        for p in self.partial_dir.iterdir():
            m = _SHARD_RE.match(p.name)
            if m:
                done.add(int(m.group(1)))
        return done

    def write_env(self, env_id: int, episodes: Sequence[EpisodeRecord]) -> Path:
        """Write all episodes of one environment as a shard, atomically; return its path."""
        env_id = int(env_id)
        if env_id < 0:
            raise DatasetError(f"env_id must be >= 0, got {env_id}")
        where = f"{self.partial_dir} (env {env_id})"
        check_episodes(episodes, self.attrs, where)
        wrong = sorted({ep.env_id for ep in episodes} - {env_id})
        if wrong:
            raise DatasetError(f"{where}: episodes of env(s) {wrong} passed to write_env")
        shard = self._shard_path(env_id)
        if shard.exists():
            raise DatasetError(f"{where}: already written to {shard.name}")
        if not self.partial_dir.is_dir():
            raise DatasetError(f"{self.partial_dir} is gone; was the dataset finalized?")
        with atomic_path(shard, synced=True, hint=_RESUME_HINT, error=DatasetError) as tmp:
            write_file(tmp, self.attrs, episodes, None)
        return shard

    def finalize(self, train_envs: Iterable[int], val_envs: Iterable[int]) -> Path:
        """Merge the shards into the final file with the given split; return its path.

        Every written env must be in exactly one of ``train_envs`` / ``val_envs``.
        """
        done = sorted(self.completed_envs())
        if not done:
            raise DatasetError(f"{self.partial_dir}: no environment has been written")
        train = env_array(train_envs, "train_envs")
        val = env_array(val_envs, "val_envs")
        check_split(train, val, set(done), str(self.final_path), exact=True)
        shards = [self._shard_path(env) for env in done]

        # Pass 1: the small episode tables, and the shape every /data array will have.
        tables: list[dict[str, np.ndarray]] = []
        arrays: dict[str, tuple[int, ...]] | None = None
        for shard in shards:
            with h5_errors(shard), h5py.File(shard, "r") as src:
                index = _inspect_shard(src, shard)
            table = index.columns | {"name": np.array(index.names, dtype=object)}
            tails = {k: s[1:] for k, s in index.arrays.items()}
            if arrays is None:
                arrays = tails
            elif arrays != tails or any(
                v.shape[1:] != tables[0][k].shape[1:] for k, v in table.items()
            ):
                raise DatasetError(
                    f"{shard}: holds arrays or columns of other shapes than {shards[0].name}"
                )
            tables.append(table)
        assert arrays is not None
        lengths = [int(t["offsets"][-1]) for t in tables]
        starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        merged = {k: np.concatenate([t[k] for t in tables]) for k in tables[0] if k != "offsets"}
        merged["offsets"] = np.concatenate(
            [[0]] + [t["offsets"][1:] + s for t, s in zip(tables, starts[:-1], strict=True)]
        ).astype(np.int64)

        with atomic_path(
            self.final_path, synced=True, hint=_RESUME_HINT, error=DatasetError
        ) as tmp:
            # The merged file holds what the shards hold; refusing up front when it cannot
            # fit avoids filling the disk (and other writers' disks) for nothing.
            needed = sum(s.stat().st_size for s in shards)
            free = shutil.disk_usage(self.final_path.parent).free
            if free < needed:
                raise OSError(
                    errno.ENOSPC,
                    f"{os.strerror(errno.ENOSPC)} (the merged file needs about "
                    f"{_size(needed)}, {_size(free)} are free)",
                )
            with h5_create(tmp) as (dst, sink):
                write_root_attrs(dst, self.attrs)
                table = dst.create_group("episodes")
                for key, col in merged.items():
                    dtype = h5py.string_dtype() if key in ("name", "extra_attrs") else col.dtype
                    table.create_dataset(key, data=col.astype(dtype), dtype=dtype)
                data = dst.create_group("data")
                out = {
                    k: data.create_dataset(
                        k,
                        shape=(int(starts[-1]), *tail),
                        dtype=TIME_DTYPE if k == "t" else ARRAY_DTYPE,
                    )
                    for k, tail in arrays.items()
                }
                # Pass 2: one bulk read and write per shard and array.
                for shard, a, b in zip(shards, starts[:-1], starts[1:], strict=True):
                    if sink.failed:
                        break  # the disk is full: stop feeding the overlay
                    with h5_errors(shard), h5py.File(shard, "r") as src:
                        for key, ds in out.items():
                            ds[int(a) : int(b)] = src["data"][key][()]
                write_split(dst, train, val)
            validate_dataset(tmp)  # before the rename: a bad merge never gets the final name
        shutil.rmtree(self.partial_dir)
        return self.final_path


def _inspect_shard(f: h5py.File, path: Path) -> DatasetIndex:
    # A shard is a dataset without a split; check it as a log so the split is not required.
    attrs = f.attrs
    if py_value(attrs.get("kind")) != "dataset":
        raise DatasetError(f"{path}: not a dataset shard")
    return inspect_file(f, path, require_split=False)


def _diff_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two JSON-like values differ (``""`` for the values themselves)."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys: list[str] = []
        for k in sorted(set(a) | set(b)):
            sub = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                keys.append(sub)
            else:
                keys.extend(_diff_keys(a[k], b[k], sub))
        return keys
    return [] if a == b else [prefix]
