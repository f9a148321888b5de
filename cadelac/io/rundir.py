"""Self-describing run directories: resolved config, versions, checkpoints, metrics.

Layout::

    <run>/config.yaml            resolved config (yaml.safe_dump; read with yaml.safe_load)
    <run>/meta.json              versions, platform, seed, time, command line, extras
    <run>/metrics.csv            one row per call to append_metrics (header on first write)
    <run>/checkpoints/epoch_0012.pt
    <run>/checkpoints/last.pt -> epoch_0012.pt   symlink (a copy where links are unsupported)
    <run>/checkpoints/best.pt -> epoch_0007.pt
    <run>/<name>.json            anything written with write_json (eval results, ...)

A directory that exists and is not empty is never reused unless the caller resumes it, so a
finished run cannot be overwritten by accident; the one exception is a run stopped before its
first checkpoint, which holds no work (:func:`is_untrained`). Every file is written under a
temporary name and renamed into place, so a crash never leaves a half-written file.
``config.yaml`` and ``meta.json`` are checked when a run directory is opened: a malformed
file, a YAML tag such as ``!!python/object`` or anything but a mapping is refused with one
line naming the file (:func:`read_config_file`).

Checkpoints are loaded with ``torch.load(..., weights_only=True)``: a checkpoint state may hold
only tensors, ``torch.dtype``/``torch.Size``/``torch.device`` and plain containers (dict, list,
tuple) of str, int, float, bool and None. Module/optimizer ``state_dict()`` outputs qualify;
numpy arrays and custom objects do not (convert them with ``torch.as_tensor`` / ``.tolist()``).
:meth:`RunDir.save_checkpoint` checks this before writing so a bad state fails at save time.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import pickle
import platform
import shutil
import sys
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import yaml

from cadelac import __version__
from cadelac.config import yaml_problem
from cadelac.errors import ConfigError, RunDirError
from cadelac.io.atomic import atomic_path, fsync_dir, is_tmp, tmp_sibling, write_text_atomic
from cadelac.io.atomic import write_error as atomic_write_error

if TYPE_CHECKING:
    import torch  # imported lazily below: `collect` and `eval` should not pay torch's import

CONFIG_FILE = "config.yaml"
META_FILE = "meta.json"
METRICS_FILE = "metrics.csv"
TRAIN_RESULTS_FILE = "train_results.json"
"""A finished training's results (:mod:`cadelac.training.loop`)."""
CHECKPOINT_DIR = "checkpoints"
INTERRUPTED_CHECKPOINT = "interrupted.pt"
"""A checkpoint saved in the middle of an epoch (Ctrl-C); never an epoch file, which best.pt
may point at."""
DEFAULT_KEEP_LAST = 3
"""Epoch checkpoints kept besides the best one."""

# Distribution names whose versions meta.json records (read from metadata: no imports).
_VERSIONED_PACKAGES: tuple[str, ...] = (
    "torch",
    "numpy",
    "mujoco",
    "pin",
    "casadi",
    "h5py",
    "scipy",
)


# --------------------------------------------------------------------------- atomic files
# Files of a run are written through cadelac.io.atomic with hidden temporary names
# (``.<name>.tmp-<pid>``), so that a listing of a run shows finished files only.


def _is_tmp(name: str) -> bool:
    """A temporary file of a run directory (left behind only by a killed writer)."""
    return is_tmp(name, hidden=True)


def _atomic_path(path: Path) -> contextlib.AbstractContextManager[Path]:
    return atomic_path(path, hidden=True, error=RunDirError)


def write_error(path: Path, e: OSError) -> RunDirError:
    """One line for a failed write of ``path`` (what the OS said, and what to do)."""
    return atomic_write_error(path, e, error=RunDirError)


def _write_text_atomic(path: Path, text: str) -> None:
    write_text_atomic(path, text, hidden=True, error=RunDirError)


# --------------------------------------------------------------------------- helpers


def _plain(value: Any, where: str = "config") -> Any:
    """``value`` as YAML/JSON-safe builtins (tuples -> lists, numpy scalars -> Python)."""
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(f"{where}: keys must be strings, got {k!r}")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise ConfigError(f"{where}: cannot store a {type(value).__name__} in a run directory")


def diff_configs(stored: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Dotted keys whose values differ between two configs (empty when they agree).

    Meant for ``--resume``: the caller compares :meth:`RunDir.stored_config` with the new
    config and decides which differences are acceptable.
    """

    def walk(a: Any, b: Any, prefix: str) -> list[str]:
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            keys: list[str] = []
            for k in sorted(set(a) | set(b)):
                sub = f"{prefix}.{k}" if prefix else str(k)
                keys.extend([sub] if k not in a or k not in b else walk(a[k], b[k], sub))
            return keys
        return [] if a == b else [prefix or "<root>"]

    return walk(_plain(dict(stored)), _plain(dict(new)), "")


def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a run's ``config.yaml`` with ``yaml.safe_load``; it must be a mapping.

    An empty file gives ``{}``. Tags that construct objects (``!!python/...``) are refused by
    the safe loader, never executed.

    Raises:
        RunDirError: unreadable, not YAML, a refused tag or not a mapping; one line that
            names the file and says what to do.
    """
    p = Path(path)
    fix = "restore the file `cadelac train` wrote, or train a new run"
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise RunDirError(f"{p}: cannot read the run's config ({e}); {fix}") from None
    try:
        loaded = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise RunDirError(f"{p} is not a valid run config: {yaml_problem(e)}; {fix}") from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise RunDirError(
            f"{p} must hold a mapping of config keys, got a {type(loaded).__name__}; {fix}"
        )
    bad = [k for k in loaded if not isinstance(k, str)]
    if bad:
        raise RunDirError(f"{p}: config keys must be strings, got {bad[0]!r}; {fix}")
    return loaded


def is_untrained(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a run directory stopped before its first checkpoint.

    True when it holds nothing but what :meth:`RunDir.create` writes before training saves
    anything (``config.yaml``, ``meta.json``, an empty ``checkpoints/``, an empty
    ``metrics.csv``) and temporary files of a killed writer. Such a directory holds no work,
    so a fresh run may reuse it. False for a missing path, a file, an empty directory (that
    needs no reuse) and anything holding a checkpoint, a metrics row or a foreign file.
    """
    p = Path(path)
    if not p.is_dir():
        return False
    entries = list(p.iterdir())
    if not entries:
        return False
    for entry in entries:
        name = entry.name
        if _is_tmp(name) or (name in (CONFIG_FILE, META_FILE) and entry.is_file()):
            continue
        if name == METRICS_FILE and entry.is_file() and entry.stat().st_size == 0:
            continue
        if (
            name == CHECKPOINT_DIR
            and entry.is_dir()
            and not entry.is_symlink()
            and all(_is_tmp(c.name) for c in entry.iterdir())
        ):
            continue
        return False
    return True


def _epoch_files(checkpoint_dir: Path) -> list[int]:
    out = []
    if checkpoint_dir.is_dir():
        for p in checkpoint_dir.glob("epoch_*.pt"):
            with contextlib.suppress(ValueError):
                out.append(int(p.stem.removeprefix("epoch_")))
    return sorted(out)


def _occupied_message(p: Path) -> str:
    """Why a fresh run cannot use ``p``, naming what it holds and what to do instead."""
    ckpt = p / CHECKPOINT_DIR
    epochs = _epoch_files(ckpt)
    if epochs or (ckpt / "last.pt").exists() or (ckpt / INTERRUPTED_CHECKPOINT).exists():
        held = f"checkpoints up to epoch {epochs[-1]}" if epochs else "a checkpoint"
        return (
            f"run directory {p} already exists and holds a trained run ({held}); pass "
            "--resume to continue it, or choose another --run"
        )
    if (p / CONFIG_FILE).is_file() and (p / META_FILE).is_file():
        return (
            f"run directory {p} already exists and is not empty (it holds {METRICS_FILE} "
            "rows); pass --resume to continue that run or choose another output path"
        )
    names = sorted(e.name for e in p.iterdir())
    shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
    return (
        f"run directory {p} already exists and is not empty ({shown}), and it is not a "
        "cadelac run; choose another output path"
    )


def _remove_leftovers(p: Path) -> None:
    """Delete what a run stopped before its first checkpoint left (see is_untrained)."""
    for entry in [*p.iterdir(), *(p / CHECKPOINT_DIR).glob(".*")]:
        if entry.is_file() and (_is_tmp(entry.name) or entry.name == METRICS_FILE):
            entry.unlink(missing_ok=True)


def _package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in _VERSIONED_PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _check_weights_only(value: Any, where: str) -> None:
    """Raise RunDirError unless ``torch.load(weights_only=True)`` can read ``value`` back."""
    import torch

    # Exact builtin types: numpy scalars subclass float/int but pickle as numpy objects.
    if type(value) in (str, int, float, bool, type(None)):
        return
    if isinstance(value, torch.Tensor | torch.dtype | torch.device):
        return
    # Exact types: subclasses (namedtuples, defaultdict) are classes the safe unpickler refuses.
    if type(value) in (dict, OrderedDict):
        for k, v in value.items():
            if not isinstance(k, str | int):
                raise RunDirError(f"checkpoint {where} has a key of type {type(k).__name__}")
            _check_weights_only(v, f"{where}[{k!r}]")
        return
    if type(value) in (list, tuple, torch.Size):
        for i, v in enumerate(value):
            _check_weights_only(v, f"{where}[{i}]")
        return
    raise RunDirError(
        f"checkpoint {where} is a {type(value).__module__}.{type(value).__name__}; checkpoints "
        "hold only tensors and plain containers (loaded with weights_only=True): convert it "
        "with torch.as_tensor(...) or .tolist()"
    )


# --------------------------------------------------------------------------- the run dir


@dataclass(frozen=True)
class RunDir:
    """A run directory; build it with :meth:`create` or :meth:`open`, not directly.

    Attributes:
        path: the directory.
        keep_last: epoch checkpoints kept by :meth:`save_checkpoint` (the best is always kept).
    """

    path: Path
    keep_last: int = DEFAULT_KEEP_LAST

    def __post_init__(self) -> None:
        if self.keep_last < 1:
            raise ConfigError(f"keep_last must be >= 1, got {self.keep_last}")
        object.__setattr__(self, "path", Path(self.path))

    # -- construction
    @classmethod
    def create(
        cls,
        path: str | os.PathLike[str],
        config: Mapping[str, Any],
        *,
        resume: bool = False,
        seed: int,
        extra: Mapping[str, Any] | None = None,
        keep_last: int = DEFAULT_KEEP_LAST,
    ) -> RunDir:
        """Create a fresh run directory, or reopen one to resume.

        A fresh run writes ``config.yaml`` (the resolved ``config``) and ``meta.json``
        (versions, platform, ``seed``, time, command line and ``extra``, e.g. the dataset
        fingerprint). With ``resume`` the directory must already be a run directory; its
        files are kept, ``meta.json`` gains an entry under ``"resumed"``, and the stored
        config is left for the caller to compare (:meth:`stored_config`, :func:`diff_configs`).

        A directory left by a run stopped before its first checkpoint (:func:`is_untrained`)
        holds no work: a fresh run writes its own ``config.yaml`` and ``meta.json`` over it.

        Raises:
            RunDirError: the directory exists and is not empty (and not untrained) without
                ``resume``; with ``resume``, it is missing or not a run directory.
        """
        p = Path(path)
        if resume:
            run = cls.open(p, keep_last=keep_last)
            run.record_resume(seed=seed, extra=extra)
            return run
        if p.exists() and not p.is_dir():
            raise RunDirError(f"run directory {p} already exists and is a file; choose another")
        plain_config = _plain(dict(config))
        if p.is_dir() and any(p.iterdir()):
            if not is_untrained(p):
                raise RunDirError(_occupied_message(p))
            _remove_leftovers(p)
        meta = {
            "cadelac_version": __version__,
            "python": platform.python_version(),
            "packages": _package_versions(),
            "platform": platform.platform(),
            "hostname": platform.node(),
            "seed": int(seed),
            "created": _now_iso(),
            "command": list(sys.argv),
            "extra": _plain(dict(extra or {}), "extra"),
        }
        p.mkdir(parents=True, exist_ok=True)
        (p / CHECKPOINT_DIR).mkdir(exist_ok=True)
        # meta.json last: its presence is what marks a complete run directory.
        _write_text_atomic(p / CONFIG_FILE, yaml.safe_dump(plain_config, sort_keys=False))
        run = cls(p, keep_last)
        run.write_json(META_FILE, meta)
        return run

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, keep_last: int = DEFAULT_KEEP_LAST) -> RunDir:
        """Open an existing run directory (for ``eval``, ``deploy``, resumed training).

        ``config.yaml`` and ``meta.json`` are read and checked here, so that a damaged or
        foreign file is refused before any work starts.

        Raises:
            RunDirError: ``path`` is missing, lacks ``config.yaml`` / ``meta.json``, or one
                of them is unreadable, malformed or not a mapping.
        """
        p = Path(path)
        if not p.is_dir():
            raise RunDirError(f"run directory {p} does not exist; create one with `cadelac train`")
        missing = [n for n in (CONFIG_FILE, META_FILE) if not (p / n).is_file()]
        if missing:
            raise RunDirError(
                f"{p} is not a cadelac run directory (missing {', '.join(missing)}); "
                "point to a directory made by `cadelac train`"
            )
        run = cls(p, keep_last)
        run.stored_config()
        run.meta()
        return run

    def record_resume(self, *, seed: int, extra: Mapping[str, Any] | None = None) -> None:
        """Add an entry under ``"resumed"`` in ``meta.json`` (time, command line, seed, extra).

        Call it once the resume has been accepted: a refused resume must leave no trace.
        """
        meta = self.meta()
        meta.setdefault("resumed", []).append(
            {"created": _now_iso(), "command": list(sys.argv), "seed": int(seed)}
            | ({"extra": _plain(dict(extra), "extra")} if extra else {})
        )
        self.write_json(META_FILE, meta)

    # -- paths
    @property
    def config_path(self) -> Path:
        return self.path / CONFIG_FILE

    @property
    def meta_path(self) -> Path:
        return self.path / META_FILE

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS_FILE

    @property
    def checkpoint_dir(self) -> Path:
        return self.path / CHECKPOINT_DIR

    # -- config and metadata
    def stored_config(self) -> dict[str, Any]:
        """The config saved at creation (:func:`read_config_file`)."""
        return read_config_file(self.config_path)

    def meta(self) -> dict[str, Any]:
        """The contents of ``meta.json``."""
        meta = self.read_json(META_FILE)
        if not isinstance(meta, dict):
            raise RunDirError(
                f"{self.meta_path} must hold a JSON object, got a {type(meta).__name__}; "
                "restore the file `cadelac train` wrote, or train a new run"
            )
        return meta

    # -- JSON files
    def _member(self, name: str) -> Path:
        p = (self.path / name).resolve()
        if not p.is_relative_to(self.path.resolve()) or p == self.path.resolve():
            raise RunDirError(f"{name!r} is not a file name inside the run directory {self.path}")
        return p

    def write_json(self, name: str, obj: Any) -> Path:
        """Write ``obj`` as JSON to ``<run>/<name>`` atomically; return the path."""
        p = self._member(name)
        p.parent.mkdir(parents=True, exist_ok=True)
        try:
            text = json.dumps(_plain(obj, name), indent=2, allow_nan=True)
        except ConfigError as e:
            raise RunDirError(str(e)) from e
        _write_text_atomic(p, text + "\n")
        return p

    def read_json(self, name: str) -> Any:
        """Read ``<run>/<name>`` as JSON."""
        p = self._member(name)
        try:
            return json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError as e:
            raise RunDirError(f"{p} does not exist") from e
        except (OSError, ValueError) as e:
            raise RunDirError(f"{p}: unreadable JSON ({e})") from None

    # -- metrics
    def append_metrics(self, row: Mapping[str, Any]) -> None:
        """Append one row to ``metrics.csv``; the first row's keys become the header.

        Later rows may omit columns (left empty) but not add new ones. Each call opens,
        writes and closes the file, so every row is on disk as soon as it returns.
        """
        if not row:
            raise RunDirError("append_metrics: empty row")
        header = self._metrics_header()
        values = {k: _plain(v, f"metrics.{k}") for k, v in row.items()}
        if header is None:
            header = list(values)
            new_file = True
        else:
            new_file = False
            unknown = [k for k in values if k not in header]
            if unknown:
                raise RunDirError(
                    f"{self.metrics_path}: columns {unknown} are not in the header {header}"
                )
        size = self.metrics_path.stat().st_size if self.metrics_path.exists() else 0
        try:
            with open(self.metrics_path, "a", newline="", encoding="utf-8") as fh:
                writer = csv.DictWriter(fh, fieldnames=header)
                if new_file:
                    writer.writeheader()
                writer.writerow(values)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as e:
            # A failed append may leave half a row: cut the file back to its last whole row.
            with contextlib.suppress(OSError), open(self.metrics_path, "rb+") as fh:
                fh.truncate(size)
            raise write_error(self.metrics_path, e) from None

    def metrics_header(self) -> list[str] | None:
        """The columns of ``metrics.csv`` (None before its first row)."""
        return self._metrics_header()

    def _metrics_header(self) -> list[str] | None:
        if not self.metrics_path.is_file() or self.metrics_path.stat().st_size == 0:
            return None
        with open(self.metrics_path, newline="", encoding="utf-8") as fh:
            return next(csv.reader(fh), None)

    def reconcile_metrics(self, epoch: int, row: Mapping[str, Any] | None) -> bool:
        """Make ``metrics.csv`` agree with a checkpoint of ``epoch`` completed epochs.

        For a resumed run. A kill can leave three disagreements, all repaired here: a torn
        last line (dropped), rows of epochs after ``epoch`` (dropped: no checkpoint holds
        their weights, and the resumed run writes them again), and the row of ``epoch``
        itself missing (a kill between the checkpoint and its row): ``row``, the copy the
        checkpoint carries, is appended. Needs an ``epoch`` column; a file without one is
        left alone. Returns whether the file changed.
        """
        changed = False
        if self.metrics_path.is_file() and self.metrics_path.stat().st_size > 0:
            text = self.metrics_path.read_text(encoding="utf-8")
            lines = text.splitlines(keepends=True)
            header = next(csv.reader([lines[0]]), [])
            if "epoch" not in header or not lines[0].endswith("\n"):
                return False
            col = header.index("epoch")
            kept = [lines[0]]
            for line in lines[1:]:
                if not line.endswith("\n"):
                    break  # torn by a kill mid-write; the rest cannot exist
                fields = next(csv.reader([line]), [])
                try:
                    if int(fields[col]) > epoch:
                        continue
                except (IndexError, ValueError):
                    continue
                kept.append(line)
            if len(kept) != len(lines):
                _write_text_atomic(self.metrics_path, "".join(kept))
                changed = True
        if (
            row is not None
            and epoch >= 1
            and int(row.get("epoch", -1)) == epoch
            and not any(int(r["epoch"]) == epoch for r in self.read_metrics())
        ):
            self.append_metrics(row)
            changed = True
        return changed

    def read_metrics(self) -> list[dict[str, str]]:
        """All rows of ``metrics.csv`` as strings (empty list when none was written)."""
        if not self.metrics_path.is_file():
            return []
        with open(self.metrics_path, newline="", encoding="utf-8") as fh:
            return list(csv.DictReader(fh))

    # -- checkpoints
    def epoch_checkpoint_path(self, epoch: int) -> Path:
        return self.checkpoint_dir / f"epoch_{epoch:04d}.pt"

    def checkpoint_epochs(self) -> list[int]:
        """Epochs with a checkpoint file, ascending."""
        return _epoch_files(self.checkpoint_dir)

    def save_checkpoint(
        self, state: Mapping[str, Any], epoch: int, *, best: bool, interrupted: bool = False
    ) -> Path:
        """Save ``state`` as ``checkpoints/epoch_XXXX.pt`` and point ``last.pt`` at it.

        With ``best`` ``best.pt`` points at it too. With ``interrupted`` (a checkpoint in
        the middle of an epoch) the file is ``checkpoints/interrupted.pt`` instead: an epoch
        file may be what ``best.pt`` points at, and must keep the weights it was saved
        with. Epoch files beyond the newest :attr:`keep_last` are deleted, except the one
        ``best.pt`` links to; an interrupted checkpoint is deleted once ``last.pt`` moves
        on. ``state`` must hold only tensors and plain containers (see the module
        docstring).

        Raises:
            RunDirError: ``state`` holds objects a ``weights_only`` load would refuse, or
                ``best`` with ``interrupted``.
        """
        if epoch < 0:
            raise RunDirError(f"epoch must be >= 0, got {epoch}")
        if best and interrupted:
            raise RunDirError("an interrupted (mid-epoch) checkpoint cannot be the best one")
        _check_weights_only(dict(state), "state")
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        target = (
            self.checkpoint_dir / INTERRUPTED_CHECKPOINT
            if interrupted
            else self.epoch_checkpoint_path(epoch)
        )
        import torch

        # Serialised in memory first: torch.save on a full disk fails with an errno-less
        # RuntimeError from its zip writer; a plain write fails with a clear OSError.
        buf = io.BytesIO()
        torch.save(dict(state), buf)
        with _atomic_path(target) as tmp:
            tmp.write_bytes(buf.getbuffer())
        self._point("last.pt", target)
        if best:
            self._point("best.pt", target)
        self._prune()
        return target

    def _point(self, alias: str, target: Path) -> None:
        """Atomically make ``checkpoints/<alias>`` refer to ``target``."""
        link = self.checkpoint_dir / alias
        tmp = tmp_sibling(link, hidden=True)
        tmp.unlink(missing_ok=True)
        try:
            os.symlink(target.name, tmp)  # relative: the run dir stays movable
        except (OSError, NotImplementedError):
            # No symlinks here (some Windows and network file systems): copy instead.
            shutil.copyfile(target, tmp)
        os.replace(tmp, link)  # a link has no content to fsync: only the rename
        fsync_dir(self.checkpoint_dir)

    def _best_target(self) -> Path | None:
        link = self.checkpoint_dir / "best.pt"
        if link.is_symlink():
            return self.checkpoint_dir / os.readlink(link)
        return None  # a copy (or absent): no epoch file depends on it

    def _prune(self) -> None:
        best = self._best_target()
        keep = {self.epoch_checkpoint_path(e) for e in self.checkpoint_epochs()[-self.keep_last :]}
        last = self.checkpoint_dir / "last.pt"
        if last.is_symlink():
            keep.add(self.checkpoint_dir / os.readlink(last))
        for e in self.checkpoint_epochs():
            p = self.epoch_checkpoint_path(e)
            if p not in keep and p != best:
                p.unlink(missing_ok=True)
        interrupted = self.checkpoint_dir / INTERRUPTED_CHECKPOINT
        if interrupted not in keep and last.is_symlink():
            interrupted.unlink(missing_ok=True)

    def repair_links(self, best_epoch: int | None = None) -> list[str]:
        """Restore ``last.pt`` / ``best.pt`` that a kill inside :meth:`save_checkpoint` left
        missing; returns the aliases restored.

        Every checkpoint file is complete (written and renamed before any alias moves), so
        the newest one is what ``last.pt`` was about to name. ``best.pt`` is pointed at the
        file of ``best_epoch`` (from the checkpoint's state) when that file exists.
        """
        restored = []
        last = self.checkpoint_dir / "last.pt"
        epochs = self.checkpoint_epochs()
        if not last.exists() and epochs:
            newest = self.epoch_checkpoint_path(epochs[-1])
            interrupted = self.checkpoint_dir / INTERRUPTED_CHECKPOINT
            if interrupted.is_file() and interrupted.stat().st_mtime_ns > newest.stat().st_mtime_ns:
                newest = interrupted
            self._point("last.pt", newest)
            restored.append("last")
        best = self.checkpoint_dir / "best.pt"
        if best_epoch is not None and best_epoch >= 1 and not best.exists():
            target = self.epoch_checkpoint_path(best_epoch)
            if target.is_file():
                self._point("best.pt", target)
                restored.append("best")
        return restored

    def _holdings(self) -> str:
        """What ``checkpoints/`` holds, in words, for error messages."""
        epochs = self.checkpoint_epochs()
        if epochs:
            return "it holds the epoch checkpoints " + ", ".join(str(e) for e in epochs)
        if (self.checkpoint_dir / INTERRUPTED_CHECKPOINT).is_file():
            return f"it holds only {INTERRUPTED_CHECKPOINT}"
        return "it holds no checkpoint: training stopped before saving one"

    def checkpoint_path(self, which: Literal["last", "best"] | str | os.PathLike[str]) -> Path:
        """Resolve ``"last"``, ``"best"``, a file name in ``checkpoints/`` or a path."""
        if which in ("last", "best"):
            p = self.checkpoint_dir / f"{which}.pt"
            if not p.exists():
                raise RunDirError(
                    f"no '{which}' checkpoint in {self.checkpoint_dir} ({self._holdings()})"
                )
            return p
        p = Path(which)
        if not p.is_absolute() and not p.exists():
            p = self.checkpoint_dir / p
        if not p.is_file():
            raise RunDirError(
                f"checkpoint {which} not found (looked in {self.checkpoint_dir}; "
                f"{self._holdings()})"
            )
        return p

    def load_checkpoint(
        self,
        which: Literal["last", "best"] | str | os.PathLike[str] = "last",
        *,
        map_location: str | torch.device = "cpu",
    ) -> dict[str, Any]:
        """Load a checkpoint with ``torch.load(..., weights_only=True)``.

        Raises:
            RunDirError: missing, truncated or corrupt file, or one holding objects other
                than tensors and plain containers.
        """
        import torch

        p = self.checkpoint_path(which)
        try:
            state = torch.load(p, map_location=map_location, weights_only=True)
        except pickle.UnpicklingError as e:
            raise RunDirError(
                f"checkpoint {p} holds objects other than tensors and plain containers, which "
                f"a weights_only load refuses (was it written by RunDir.save_checkpoint?): {e}"
            ) from e
        except (RuntimeError, EOFError, OSError, ValueError) as e:
            raise RunDirError(f"checkpoint {p} is truncated or corrupt ({e})") from e
        if not isinstance(state, dict):
            raise RunDirError(f"checkpoint {p} holds a {type(state).__name__}, expected a dict")
        return state


_ROBOT_KEYS = ("robot", "data.robot", "dataset.robot", "model.robot", "extra.robot")


def _lookup(d: Mapping[str, Any], dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return None
        cur = cur[part]
    return cur


def trained_robot(run_dir: Path) -> str | None:
    """The arm a run was trained for, from its config or meta (or its dataset's attrs);
    None when the run records none.

    Raises:
        RunDirError: ``run_dir`` is not a readable run directory.
    """
    run = RunDir.open(run_dir)
    sources: list[Mapping[str, Any]] = [run.stored_config(), run.meta()]
    for src in sources:
        for key in _ROBOT_KEYS:
            v = _lookup(src, key)
            if isinstance(v, str) and v:
                return v
    for src in sources:
        for key in ("data", "dataset", "data_path", "extra.dataset", "extra.data"):
            v = _lookup(src, key)
            if isinstance(v, str) and v.endswith(".h5") and Path(v).is_file():
                from cadelac.io.reader import open_dataset

                with open_dataset(v) as ds:
                    return ds.attrs.robot
    return None
