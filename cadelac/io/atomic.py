"""Atomic files: a reader sees a file's old content or its new one, never half of it.

Every writer of the project that replaces a whole file goes through :func:`atomic_path`:

1. the content is written to a temporary sibling ``<name>.tmp-<pid>`` (or, for files inside
   a run directory, the hidden ``.<name>.tmp-<pid>``) in the same directory, so that the
   rename below stays on one file system;
2. the temporary file is fsync'ed (unless its writer already did, ``synced=True``);
3. it is renamed onto the final name with ``os.replace`` (atomic on POSIX), and the
   directory is fsync'ed so that the rename itself survives a power cut;
4. on any error the temporary file is removed, the final name keeps its old content, and an
   ``OSError`` (a full disk, a quota, a lost mount) becomes one line naming the final path,
   what the OS said and what to do (:func:`write_error`).

The pid in the temporary name keeps concurrent writers apart and tells a later sweep
(:func:`remove_stale_tmp`) whether the writer is still alive: a writer killed by SIGKILL
cannot remove its own temporary file.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import TypeVar

from cadelac.errors import CadelacError

FREE_SPACE_HINT = "free some space and run it again"
"""What to do after a failed write, unless the writer knows better (e.g. ``--resume``)."""

_TMP_RE = re.compile(r"^(?P<base>.+)\.tmp-(?P<pid>\d+)$")

E = TypeVar("E", bound=CadelacError)


def tmp_sibling(path: Path, *, hidden: bool = False) -> Path:
    """The temporary name under which ``path`` is written by this process.

    ``hidden=True`` prefixes a dot (``.<name>.tmp-<pid>``): run directories use it so that a
    listing of a run shows only finished files; datasets and logs use ``<name>.tmp-<pid>``.
    """
    return path.with_name(f"{'.' if hidden else ''}{path.name}.tmp-{os.getpid()}")


def is_tmp(name: str, *, hidden: bool = False) -> bool:
    """Whether ``name`` is a temporary file of :func:`tmp_sibling` (``hidden`` as there)."""
    return bool(_TMP_RE.match(name)) and (name.startswith(".") or not hidden)


def fsync_file(path: Path) -> None:
    """Flush ``path``'s content to the disk."""
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def fsync_dir(path: Path) -> None:
    """Make a rename in directory ``path`` durable (a no-op where directories cannot be opened)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def commit(tmp: Path, final: Path, *, synced: bool = False) -> None:
    """Flush ``tmp`` (unless ``synced``), rename it onto ``final`` and make the rename durable."""
    if not synced:
        fsync_file(tmp)
    os.replace(tmp, final)
    fsync_dir(final.parent)


def write_error(path: Path, e: OSError, *, error: type[E], hint: str = FREE_SPACE_HINT) -> E:
    """One line for a failed write of ``path``, as an ``error``.

    The line reads ``<path>: cannot write: <what the OS said> (errno N); <hint>``.
    """
    why = e.strerror or str(e)
    code = f" (errno {e.errno})" if e.errno else ""
    return error(f"{path}: cannot write: {why}{code}; {hint}")


@contextlib.contextmanager
def write_errors(
    path: Path, *, hint: str = FREE_SPACE_HINT, error: type[CadelacError] = CadelacError
) -> Iterator[None]:
    """Turn an ``OSError`` raised inside the block into :func:`write_error`'s one line."""
    try:
        yield
    except OSError as e:
        raise write_error(path, e, hint=hint, error=error) from e


@contextlib.contextmanager
def atomic_path(
    path: Path,
    *,
    hidden: bool = False,
    synced: bool = False,
    hint: str = FREE_SPACE_HINT,
    error: type[CadelacError] = CadelacError,
) -> Iterator[Path]:
    """Yield the temporary sibling of ``path`` to write; on success commit it onto ``path``.

    Args:
        path: the final file.
        hidden: name the temporary file ``.<name>.tmp-<pid>`` (see :func:`tmp_sibling`).
        synced: the block fsyncs the file itself (the HDF5 writers do, see
            :class:`cadelac.io.hdf5.NoFailFile`); skip the second fsync.
        hint: what the error line tells the user to do.
        error: the exception class raised for an ``OSError``.

    Raises:
        error: the write, fsync or rename failed; ``path`` keeps its old content and the
            temporary file is gone. Other exceptions of the block pass unchanged (and also
            remove the temporary file).
    """
    tmp = tmp_sibling(path, hidden=hidden)
    try:
        with write_errors(path, hint=hint, error=error):
            yield tmp
            commit(tmp, path, synced=synced)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(
    path: Path, text: str, *, hidden: bool = False, error: type[CadelacError] = CadelacError
) -> None:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_path`."""
    with atomic_path(path, hidden=hidden, error=error) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # someone else's live process, or a pid we cannot probe: keep its file
    return True


def remove_stale_tmp(directory: Path, base: str | None = None) -> list[Path]:
    """Remove ``<name>.tmp-<pid>`` files in ``directory`` whose writer process is gone.

    A writer killed by SIGKILL (or a power cut) cannot remove its temporary file; one that
    is alive may still be writing it, so only files of dead pids go. ``base`` limits the
    sweep to temporaries of that one final name. Returns the removed paths.
    """
    removed: list[Path] = []
    if not directory.is_dir():
        return removed
    for p in directory.iterdir():
        m = _TMP_RE.match(p.name)
        if m is None or (base is not None and m.group("base") != base):
            continue
        if int(m.group("pid")) == os.getpid() or _pid_alive(int(m.group("pid"))):
            continue
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
    return removed
