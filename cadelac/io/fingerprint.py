"""A content fingerprint of a dataset, which run directories record next to the weights."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import h5py
import numpy as np

from cadelac.io.hdf5 import h5_errors, py_value
from cadelac.io.schema import FORMAT
from cadelac.io.validation import validate_dataset

_UNHASHED_FILE_ATTRS = frozenset({"created", "cadelac_version"})
"""Attributes left out of the fingerprint: they change with every collection of the same data."""


def dataset_fingerprint(path: str | os.PathLike[str]) -> str:
    """SHA-256 hex digest of a dataset's content, for run directories to record.

    Covers the file attributes (except ``created`` and ``cadelac_version``, so re-collecting
    identical data gives the same digest), the episode table, the split and every array's
    name, shape, dtype and bytes: unlike a sample of rows, hashing every byte catches any
    edit (it reads the file once, in blocks).
    """
    p = Path(path)
    validate_dataset(p)
    h = hashlib.sha256()

    def feed(*parts: object) -> None:
        for part in parts:
            h.update(repr(part).encode())
            h.update(b"\0")

    def feed_group(g: h5py.Group) -> None:
        for key in sorted(g):
            d = g[key]
            feed(key, d.dtype.str, d.shape)
            if d.dtype.kind == "O":
                feed(d.asstr()[()].tolist())
            else:
                # Column by column in blocks, so memory stays bounded on large files.
                step = max(1, (1 << 24) // max(1, d.dtype.itemsize * int(np.prod(d.shape[1:]))))
                for a in range(0, d.shape[0], step):
                    h.update(np.ascontiguousarray(d[a : a + step]).data)

    with h5_errors(p), h5py.File(p, "r") as f:
        feed(FORMAT)
        for key in sorted(f.attrs):
            if key not in _UNHASHED_FILE_ATTRS:
                v = f.attrs[key]
                feed(key, v.tolist() if isinstance(v, np.ndarray) else py_value(v))
        for group in ("episodes", "split", "data"):
            if group in f:
                feed(group)
                feed_group(f[group])
    return h.hexdigest()
