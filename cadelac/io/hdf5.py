"""HDF5 plumbing shared by the dataset reader and writers.

* :func:`h5_errors` turns HDF5's reports of a truncated or corrupt file into one
  :class:`~cadelac.errors.DatasetError` line;
* :func:`py_value` reads an attribute back as a plain Python value;
* :class:`NoFailFile` and :func:`h5_create` let a writer survive a full disk (HDF5 itself
  cannot, see the class).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cadelac.errors import DatasetError


def py_value(value: Any) -> Any:
    """An h5py attribute value as a plain Python value (scalars unwrapped, bytes decoded)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


@contextlib.contextmanager
def h5_errors(path: Path) -> Iterator[None]:
    # HDF5 reports truncation and corruption as OSError (or RuntimeError on broken metadata).
    try:
        yield
    except (OSError, RuntimeError) as e:
        raise DatasetError(f"{path}: truncated or corrupt HDF5 file ({e})") from e


class NoFailFile:
    """Write-side file object for h5py's ``fileobj`` driver that never fails a write.

    HDF5 cannot recover from a failed write while it flushes or closes a file: on a full
    disk (``ENOSPC``) h5py raises "Can't decrement id ref count" and then segfaults in
    ``File.close`` (h5py issue #914, a bug of the library), killing the writing process.
    This object stands between HDF5 and the disk: the first ``OSError`` of a
    ``pwrite`` is recorded instead of raised, every later write goes to an in-memory overlay
    (so that what HDF5 reads back is what it wrote and it finishes its close normally), and
    :meth:`finish` raises the recorded error after HDF5 is done, when the caller can remove
    the temporary file and report the path. :attr:`failed` lets a writer stop writing bulk
    data once the disk is full, which bounds the overlay to one array.

    The logical size (HDF5's end of file) is tracked here; the file on disk is truncated to
    it in :meth:`finish`, then fsync'ed.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o666)
        self._pos = 0
        self._end = 0
        self._overlay: list[tuple[int, bytes]] = []  # (offset, bytes) written after a failure
        self.error: OSError | None = None

    @property
    def failed(self) -> bool:
        return self.error is not None

    # -- the file-object protocol h5py's driver uses: seek, tell, readinto, write, truncate,
    # -- flush
    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if whence == os.SEEK_SET:
            self._pos = int(offset)
        elif whence == os.SEEK_CUR:
            self._pos += int(offset)
        else:
            self._pos = self._end + int(offset)
        return self._pos

    def tell(self) -> int:
        return self._pos

    def read(self, size: int = -1) -> bytes:
        n = max(0, self._end - self._pos) if size < 0 else int(size)
        buf = bytearray(n)
        self.readinto(buf)
        return bytes(buf)

    def readinto(self, buf: Any) -> int:
        out = memoryview(buf).cast("B")
        n = out.nbytes
        got = os.pread(self._fd, n, self._pos) if n else b""
        out[: len(got)] = got
        out[len(got) :] = bytes(n - len(got))  # past the end of the disk file: zeros
        lo, hi = self._pos, self._pos + n
        for off, data in self._overlay:  # later writes win, as on a disk
            a, b = max(lo, off), min(hi, off + len(data))
            if a < b:
                out[a - lo : b - lo] = data[a - off : b - off]
        self._pos += n
        return n

    def write(self, data: Any) -> int:
        mv = memoryview(data).cast("B")
        n = mv.nbytes
        if self.error is None:
            try:
                done = 0
                while done < n:
                    done += os.pwrite(self._fd, mv[done:], self._pos + done)
            except OSError as e:
                self.error = e
        if self.error is not None:
            self._overlay.append((self._pos, bytes(mv)))
        self._pos += n
        self._end = max(self._end, self._pos)
        return n

    def truncate(self, size: int | None = None) -> int:
        self._end = self._pos if size is None else int(size)
        return self._end

    def flush(self) -> None:
        # Durability comes from the fsync in finish(); HDF5 flushes often.
        return None

    def finish(self) -> None:
        """Truncate the disk file to HDF5's size, fsync and close it; raise a recorded error."""
        try:
            if self.error is None:
                try:
                    os.ftruncate(self._fd, self._end)
                    os.fsync(self._fd)
                except OSError as e:
                    self.error = e
        finally:
            os.close(self._fd)
            self._overlay.clear()
        if self.error is not None:
            raise self.error

    def abandon(self) -> None:
        """Close without syncing (the caller removes the file)."""
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._overlay.clear()


@contextlib.contextmanager
def h5_create(path: Path) -> Iterator[tuple[h5py.File, NoFailFile]]:
    """Create the HDF5 file ``path`` through a :class:`NoFailFile`, closed and fsync'ed on
    exit; an ``OSError`` of the disk is raised only after HDF5 has closed the file."""
    sink = NoFailFile(path)
    try:
        with h5py.File(sink, "w") as f:
            yield f, sink
    except BaseException:
        sink.abandon()
        raise
    sink.finish()
