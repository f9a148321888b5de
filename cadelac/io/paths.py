"""Output paths checked before any work starts (collection, training, evaluation, motion).

A run that computes for an hour, or moves a robot, and then cannot write its result has lost
everything; so every command checks its outputs first: the path names a file (or a
directory) and is not the other kind, and the place it will be created in is writable. Whether
an existing output may be replaced (``--force``, ``--resume``) is each command's own rule.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from cadelac.errors import ConfigError


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe(directory: Path) -> str | None:
    """Why a file cannot be created in ``directory`` (None: it can).

    A real probe file, not ``os.access``: that answers yes for root on a read-only mount or
    in ``/proc``.
    """
    try:
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".cadelac-probe-"):
            pass
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def _check_creatable(path: Path, flag: str) -> None:
    """``path`` does not exist: its nearest existing ancestor must be a writable directory."""
    base = _nearest_existing(path)
    if not base.is_dir():
        raise ConfigError(f"{flag} {path}: {base} is a file, not a directory")
    why = _probe(base)
    if why is not None:
        raise ConfigError(
            f"{flag} {path}: cannot create it in {base}, which is not writable ({why})"
        )


def check_output_file(path: str | os.PathLike[str], flag: str = "--out") -> Path:
    """Check that ``path`` can be written as a file (e.g. an HDF5 dataset).

    Raises:
        ConfigError: an empty path, a directory, or a place that is not writable.
    """
    if str(path).strip() == "":
        raise ConfigError(f"{flag} must name a file, got an empty path")
    p = Path(path)
    if p.name in ("", ".", ".."):
        raise ConfigError(f"{flag} must name a file, got {str(path)!r}")
    if p.is_dir():
        raise ConfigError(f"{flag} {p} is a directory; give a file name such as {p / 'data.h5'}")
    if p.exists():
        # Replaced through a temporary file beside it, so the directory must take new files.
        why = _probe(p.absolute().parent)
        if why is not None:
            raise ConfigError(f"{flag} {p} exists and cannot be replaced ({why})")
    else:
        _check_creatable(p, flag)
    return p


def check_output_dir(path: str | os.PathLike[str], flag: str = "--out") -> Path:
    """Check that ``path`` is, or can be created as, a writable directory.

    Raises:
        ConfigError: an empty path, an existing file, or a place that is not writable.
    """
    if str(path).strip() == "":
        raise ConfigError(f"{flag} must name a directory, got an empty path")
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ConfigError(f"{flag} {p} is a file; give a directory")
        why = _probe(p)
        if why is not None:
            raise ConfigError(f"{flag} {p} is not writable ({why})")
    else:
        _check_creatable(p, flag)
    return p
