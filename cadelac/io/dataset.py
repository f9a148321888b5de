"""HDF5 dataset schema, version 1: episodes of joint trajectories with their reference.

One file holds file-level attributes (robot, control period ``dt`` [s], joint names, the
resolved config, seed, kind), an episode table ``/episodes`` (one row per episode, named
``e003_t017`` for env 3, trajectory 17, with its payload, seed, initial state, reference
coefficients and row offsets), the per-sample arrays ``/data/<field>`` of all episodes
concatenated along time, and, for collected datasets, the env split ``/split``. The layout,
dtypes and units are specified in ``docs/dataset_format.md``.

The layout is columnar (like LeRobot's frames + episode index) rather than one HDF5 group
per episode: the 1.01 M-sample dataset has 2020 episodes, and 22 k small HDF5 objects made
validation, loading and merging take 5-10 s each; with columns they take 0.02 s, ~1 s and
~2 s.

Collected datasets are written through :class:`DatasetBuilder`, one shard file per
environment in ``<final>.partial/``, so an interrupted collection never leaves a half-written
file under the final name and can be resumed. Episode logs of ``eval``/``deploy`` are written
in one go by :func:`write_log`. Both are read with :func:`open_dataset`.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, NamedTuple, NoReturn

import h5py
import numpy as np
from numpy.typing import DTypeLike

from cadelac import __version__
from cadelac.errors import ConfigError, DatasetError

FORMAT = "cadelac-dataset"
"""Value of the ``format`` file attribute that marks a cadelac dataset."""

SCHEMA_VERSION = 1
"""Newest schema version this code reads and the one it writes."""

KINDS: tuple[str, ...] = ("dataset", "eval-log", "deploy-log")
"""Allowed values of the ``kind`` file attribute."""

REQUIRED_ARRAYS: tuple[str, ...] = (
    "q",  # measured joint positions [rad]
    "qd",  # measured joint velocities [rad/s]
    "qdd",  # joint accelerations as the learner sees them (finite differences) [rad/s²]
    "qdd_true",  # simulator accelerations [rad/s²]
    "tau",  # applied joint torques [N·m]
    "tau_nom",  # nominal inverse dynamics tau_nom(q, qd, qdd) [N·m]
    "tau_res",  # residual tau - tau_nom [N·m]
    "q_ref",  # reference positions [rad]
    "qd_ref",  # reference velocities [rad/s]
    "qdd_ref",  # reference accelerations [rad/s²]
)
"""The ``(T, nq)`` arrays every episode holds, besides the time stamps ``t`` (T,)."""

REQUIRED_FILE_ATTRS: tuple[str, ...] = (
    "format",
    "schema_version",
    "robot",
    "dt",
    "joint_names",
    "config",
    "cadelac_version",
    "seed",
    "created",
    "kind",
)
REQUIRED_EPISODE_ATTRS: tuple[str, ...] = (
    "env_id",
    "traj_id",
    "payload_mass",
    "payload_com",
    "seed",
    "q0",
)
COEFF_ATTRS: tuple[str, ...] = ("coeff_a", "coeff_b")
"""Fourier coefficients of the excitation reference; required in ``kind == "dataset"``."""

EPISODE_COLUMNS: tuple[str, ...] = (
    "name",
    *REQUIRED_EPISODE_ATTRS,
    "offsets",
    "extra_attrs",
)
"""Datasets of the ``/episodes`` table present in every file (plus :data:`COEFF_ATTRS`)."""

TIME_DTYPE = np.float64
"""On-disk dtype of ``t``: float32 would lose sub-millisecond resolution on long logs."""
ARRAY_DTYPE = np.float32
"""On-disk dtype of every other array: halves the file (1.01 M samples: ~290 MB, not ~570 MB)."""

_CHECK_BLOCK_BYTES = 1 << 24
"""Rows per block of :meth:`Dataset.check_values`: 16 MiB of one array at a time."""

UNLOADED_ENV_ID = 0
"""By convention env 0 carries no payload; :func:`split_envs` always puts it in train."""

AttrValue = bool | int | float | str | np.ndarray
SplitName = Literal["train", "val"]

_NAME_RE = re.compile(r"^e(\d+)_t(\d+)$")
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_SHARD_RE = re.compile(r"^env_(\d{4,})\.h5$")
# Attributes excluded from the fingerprint: they change with every collection of the same data.
_UNHASHED_FILE_ATTRS = frozenset({"created", "cadelac_version"})
# Attributes that must agree between an interrupted collection and the one resuming it.
_RESUME_KEYS: tuple[str, ...] = (
    "schema_version",
    "robot",
    "dt",
    "joint_names",
    "config",
    "seed",
    "kind",
)


_RESUME_HINT = "free some space and rerun with --resume (finished environments are kept)"
"""How to go on after a dataset write failed: the finished shards stay."""


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def episode_name(env_id: int, traj_id: int) -> str:
    """Group name of an episode: ``e003_t017`` for env 3, trajectory 17."""
    return f"e{env_id:03d}_t{traj_id:03d}"


def _name_key(name: str) -> tuple[int, int, str]:
    # Sort numerically so that e1000_* follows e999_* (h5py lists names lexically).
    m = _NAME_RE.match(name)
    return (int(m.group(1)), int(m.group(2)), name) if m else (1 << 62, 0, name)


# --------------------------------------------------------------------------- value objects


@dataclass(frozen=True)
class DatasetAttrs:
    """File-level attributes of a dataset or episode log.

    Attributes:
        robot: registry name of the arm (``"panda"``).
        dt: control period, the spacing of the samples [s].
        joint_names: actuated joints, in the order of the array columns; ``nq`` entries.
        config: the resolved configuration that produced the file (JSON-serialisable).
        seed: master seed of the run.
        kind: ``"dataset"`` (collected data) or ``"eval-log"`` / ``"deploy-log"``.
        cadelac_version: version of the writing code.
        created: creation time, ISO 8601 (UTC).
        schema_version: layout version, :data:`SCHEMA_VERSION` for files written here.
    """

    robot: str
    dt: float
    joint_names: tuple[str, ...]
    config: Mapping[str, Any]
    seed: int
    kind: str = "dataset"
    cadelac_version: str = __version__
    created: str = field(default_factory=_now_iso)
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        if not isinstance(self.robot, str) or not self.robot:
            raise DatasetError(f"attribute 'robot' must be a non-empty string, got {self.robot!r}")
        dt = float(self.dt)
        if not np.isfinite(dt) or dt <= 0.0:
            raise DatasetError(f"attribute 'dt' must be a finite period > 0 s, got {self.dt}")
        names = tuple(str(n) for n in self.joint_names)
        if not names or len(set(names)) != len(names):
            raise DatasetError(
                f"attribute 'joint_names' must be non-empty and unique, got {list(names)}"
            )
        if self.kind not in KINDS:
            raise DatasetError(f"attribute 'kind' must be one of {KINDS}, got {self.kind!r}")
        if not isinstance(self.config, Mapping):
            raise DatasetError(f"attribute 'config' must be a mapping, got {type(self.config)}")
        try:
            # A JSON round trip copies the config and normalises it (tuples -> lists) so that
            # it compares equal to what a reader gets back.
            config = json.loads(json.dumps(self.config, sort_keys=True, allow_nan=False))
        except (TypeError, ValueError) as e:
            raise DatasetError(f"attribute 'config' is not JSON-serialisable: {e}") from e
        object.__setattr__(self, "config", config)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "schema_version", int(self.schema_version))

    @property
    def nq(self) -> int:
        """Number of actuated joints, the column count of every ``(T, nq)`` array."""
        return len(self.joint_names)

    @property
    def world(self) -> str:
        """The simulated world the data come from (``config.sim.world``): ``"realistic"`` or
        ``"ideal"``; files written before the world setting existed are ``"ideal"``."""
        sim = self.config.get("sim")
        world = sim.get("world") if isinstance(sim, Mapping) else None
        return world if isinstance(world, str) else "ideal"

    def config_json(self) -> str:
        """The config as canonical JSON (sorted keys), as stored in the ``config`` attribute."""
        return json.dumps(self.config, sort_keys=True, allow_nan=False)

    def to_json_dict(self) -> dict[str, Any]:
        """All attributes as plain JSON values (``meta.json`` of a shard directory)."""
        return {
            "format": FORMAT,
            "schema_version": self.schema_version,
            "robot": self.robot,
            "dt": self.dt,
            "joint_names": list(self.joint_names),
            "config": json.loads(self.config_json()),
            "cadelac_version": self.cadelac_version,
            "seed": self.seed,
            "created": self.created,
            "kind": self.kind,
        }

    def _to_h5(self) -> dict[str, Any]:
        d = self.to_json_dict()
        d["config"] = self.config_json()
        return d

    @classmethod
    def _from_h5(cls, attrs: h5py.AttributeManager, where: str) -> DatasetAttrs:
        """Parse and check the file attributes; ``where`` prefixes every message."""
        fmt = _py(attrs["format"]) if "format" in attrs else None
        if fmt != FORMAT:
            raise DatasetError(
                f"{where}: not a cadelac dataset (attribute 'format' is {fmt!r}, "
                f"expected {FORMAT!r})"
            )
        if "schema_version" not in attrs:
            raise DatasetError(f"{where}: missing file attribute 'schema_version'")
        version = _py(attrs["schema_version"])
        if not isinstance(version, int) or isinstance(version, bool) or version < 1:
            raise DatasetError(f"{where}: invalid schema_version {version!r}")
        if version > SCHEMA_VERSION:
            raise DatasetError(
                f"{where}: schema version {version} is newer than supported "
                f"{SCHEMA_VERSION}; upgrade cadelac"
            )
        missing = [k for k in REQUIRED_FILE_ATTRS if k not in attrs]
        if missing:
            raise DatasetError(f"{where}: missing file attribute(s) {', '.join(missing)}")
        try:
            config = json.loads(_py(attrs["config"]))
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{where}: file attribute 'config' is not valid JSON: {e}") from e
        joint_names = attrs["joint_names"]
        if not isinstance(joint_names, np.ndarray) or joint_names.ndim != 1:
            raise DatasetError(f"{where}: file attribute 'joint_names' must be a list of strings")
        try:
            return cls(
                robot=str(_py(attrs["robot"])),
                dt=float(_py(attrs["dt"])),
                joint_names=tuple(str(_py(n)) for n in joint_names),
                config=config,
                seed=int(_py(attrs["seed"])),
                kind=str(_py(attrs["kind"])),
                cadelac_version=str(_py(attrs["cadelac_version"])),
                created=str(_py(attrs["created"])),
                schema_version=version,
            )
        except DatasetError as e:
            raise DatasetError(f"{where}: {e}") from e
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{where}: malformed file attribute: {e}") from e


def _py(value: Any) -> Any:
    """An h5py attribute value as a plain Python value (scalars unwrapped, bytes decoded)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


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
        return _py(value)  # type: ignore[no-any-return]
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


# --------------------------------------------------------------------------- file I/O helpers


def _fsync_path(path: Path) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    # Makes the rename itself durable; not every platform can open a directory.
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _commit(tmp: Path, final: Path, *, synced: bool = False) -> None:
    """Flush ``tmp`` to disk (unless ``synced``) and rename it onto ``final`` atomically."""
    if not synced:
        _fsync_path(tmp)
    os.replace(tmp, final)
    _fsync_dir(final.parent)


@contextlib.contextmanager
def _removing_on_error(tmp: Path) -> Iterator[None]:
    try:
        yield
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def _h5_errors(path: Path) -> Iterator[None]:
    # HDF5 reports truncation and corruption as OSError (or RuntimeError on broken metadata).
    try:
        yield
    except (OSError, RuntimeError) as e:
        raise DatasetError(f"{path}: truncated or corrupt HDF5 file ({e})") from e


@contextlib.contextmanager
def _write_errors(path: Path, hint: str) -> Iterator[None]:
    """Turn an ``OSError`` while writing ``path`` (full disk, quota, permissions, I/O error)
    into one :class:`DatasetError` line naming the path; ``hint`` says how to go on."""
    try:
        yield
    except OSError as e:
        reason = e.strerror or str(e)
        code = f" (errno {e.errno})" if e.errno is not None else ""
        raise DatasetError(f"{path}: cannot write: {reason}{code}; {hint}") from e


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.0f} kB"


def _tmp_name(path: Path) -> Path:
    # The pid keeps concurrent writers apart; the suffix keeps tmp files out of shard listings.
    return path.with_name(f"{path.name}.tmp-{os.getpid()}")


_TMP_RE = re.compile(r"^(?P<base>.+)\.tmp-(?P<pid>\d+)$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # someone else's live process, or a pid we cannot probe: keep its file
    return True


def _remove_stale_tmp(directory: Path, base: str | None = None) -> list[Path]:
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


class _NoFailFile:
    """Write-side file object for h5py's ``fileobj`` driver that never fails a write.

    HDF5 cannot recover from a failed write while it flushes or closes a file: on a full
    disk (``ENOSPC``) h5py raises "Can't decrement id ref count" and then segfaults in
    ``File.close`` (h5py issue #914, a bug of the library). ``collect`` and ``eval`` died
    that way. This object stands between HDF5 and the disk: the first ``OSError`` of a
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
def _h5_create(path: Path) -> Iterator[tuple[h5py.File, _NoFailFile]]:
    """Create the HDF5 file ``path`` through a :class:`_NoFailFile`, closed and fsync'ed on
    exit; an ``OSError`` of the disk is raised only after HDF5 has closed the file."""
    sink = _NoFailFile(path)
    try:
        with h5py.File(sink, "w") as f:
            yield f, sink
    except BaseException:
        sink.abandon()
        raise
    sink.finish()


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot store {type(value)} as an attribute")


def _episode_columns(episodes: Sequence[EpisodeRecord]) -> dict[str, np.ndarray]:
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


def _check_episodes(episodes: Sequence[EpisodeRecord], attrs: DatasetAttrs, where: str) -> None:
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


def _write_root_attrs(f: h5py.File, attrs: DatasetAttrs) -> None:
    for key, value in attrs._to_h5().items():
        f.attrs[key] = value


def _write_split(f: h5py.File, train_envs: np.ndarray, val_envs: np.ndarray) -> None:
    g = f.create_group("split")
    g.create_dataset("train_envs", data=train_envs.astype(np.int64))
    g.create_dataset("val_envs", data=val_envs.astype(np.int64))


def _write_file(
    path: Path,
    attrs: DatasetAttrs,
    episodes: Sequence[EpisodeRecord],
    split: tuple[np.ndarray, np.ndarray] | None,
) -> None:
    """Write ``episodes`` (already checked) in the columnar layout of schema version 1.

    The file is complete, closed and fsync'ed on return. A disk error (e.g. ``ENOSPC``)
    raises ``OSError`` once HDF5 has closed the file (see :class:`_NoFailFile`); the caller
    removes ``path``.
    """
    episodes = _ordered(episodes)
    with _h5_create(path) as (f, sink):
        _write_root_attrs(f, attrs)
        table = f.create_group("episodes")
        for key, col in _episode_columns(episodes).items():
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
            _write_split(f, *split)


def _env_array(ids: Iterable[int], name: str) -> np.ndarray:
    a = np.asarray(list(ids), dtype=np.int64).reshape(-1)
    if np.unique(a).size != a.size:
        raise DatasetError(f"'{name}' lists an env id twice: {a.tolist()}")
    return np.sort(a)


def _check_split(
    train: np.ndarray, val: np.ndarray, env_ids: set[int], where: str, *, exact: bool
) -> None:
    both = set(train.tolist()) & set(val.tolist())
    if both:
        raise DatasetError(f"{where}: env(s) {sorted(both)} are in both train_envs and val_envs")
    listed = set(train.tolist()) | set(val.tolist())
    unknown = listed - env_ids
    if unknown:
        raise DatasetError(f"{where}: split lists env(s) {sorted(unknown)} that have no episodes")
    if exact and listed != env_ids:
        raise DatasetError(
            f"{where}: env(s) {sorted(env_ids - listed)} are in neither train_envs nor val_envs"
        )


def split_envs(
    env_ids: Iterable[int], val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Split environments into sorted ``(train, val)`` id arrays.

    ``round(val_fraction * n)`` envs go to validation, never the unloaded env
    :data:`UNLOADED_ENV_ID`, and train keeps at least one env. The choice ranks envs by
    ``sha256(seed, env_id)``, so it is identical on every platform and numpy version (a
    numpy ``Generator`` stream may change between releases).
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ConfigError(f"val_fraction must be in [0, 1), got {val_fraction}")
    ids = np.unique(np.asarray(list(env_ids), dtype=np.int64))
    if ids.size == 0:
        raise DatasetError("split_envs: no env ids given")
    candidates = [int(e) for e in ids if e != UNLOADED_ENV_ID]
    n_val = min(int(np.floor(val_fraction * ids.size + 0.5)), len(candidates), ids.size - 1)

    def rank(env: int) -> bytes:
        return hashlib.sha256(f"{int(seed)}:{env}".encode()).digest()

    val = np.sort(np.asarray(sorted(candidates, key=rank)[:n_val], dtype=np.int64))
    train = np.setdiff1d(ids, val).astype(np.int64)
    return train, val


# --------------------------------------------------------------------------- validation


class _Index(NamedTuple):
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


def _inspect(f: h5py.File, path: Path, *, require_split: bool = True) -> _Index:
    """Check attributes, the episode table and array shapes (no bulk data is read).

    ``require_split=False`` accepts a collected dataset without ``/split`` (a shard).
    """
    where = str(path)
    attrs = DatasetAttrs._from_h5(f.attrs, where)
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
        _check_split(train, val, set(columns["env_id"].tolist()), where, exact=False)
    return _Index(attrs, columns, names, arrays, train, val)


def validate_dataset(path: str | os.PathLike[str], *, values: bool = False) -> DatasetAttrs:
    """Check that ``path`` is a readable cadelac dataset or log; return its attributes.

    Checks the HDF5 signature, the ``format`` marker, the schema version, the file
    attributes, the episode table, every array's shape (``nq == len(joint_names)``) and the
    split. Reads metadata and the small episode table only, so it is cheap on large files.
    ``values=True`` also reads every array once (:meth:`Dataset.check_values`): finite
    samples and strictly increasing ``t`` within each episode.

    Raises:
        DatasetError: naming the file and the offending field (and episode, for values).
    """
    if values:
        with open_dataset(path) as ds:
            ds.check_values()
            return ds.attrs
    p = _precheck(path)
    with _h5_errors(p), h5py.File(p, "r") as f:
        return _inspect(f, p).attrs


def _precheck(path: str | os.PathLike[str]) -> Path:
    """The checks that come before HDF5 can open the file at all."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such dataset file")
    if not p.is_file():
        raise DatasetError(f"{p}: not a file")
    if not h5py.is_hdf5(p):
        raise DatasetError(f"{p}: not an HDF5 file")
    return p


# --------------------------------------------------------------------------- reading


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
        self.path = _precheck(path)
        with _h5_errors(self.path):
            self._file = h5py.File(self.path, "r")
            try:
                self._index = _inspect(self._file, self.path)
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

    # -- data
    def episode(self, name: str, *, dtype: DTypeLike = np.float32) -> EpisodeRecord:
        """Read one whole episode (``t`` as float64, the other arrays as ``dtype``)."""
        i = self._position.get(name)
        if i is None:
            raise DatasetError(f"{self.path}: no episode '{name}'")
        cols = self._index.columns
        a, b = int(cols["offsets"][i]), int(cols["offsets"][i + 1])
        with _h5_errors(self.path):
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

    def _where(self, row: int) -> str:
        """``episode e003_t017 (env 3, traj 17), sample k`` for a global row of ``/data``."""
        offsets = self._index.offsets
        e = int(np.searchsorted(offsets, row, side="right")) - 1
        cols = self._index.columns
        return (
            f"episode {self._index.names[e]} (env {int(cols['env_id'][e])}, traj "
            f"{int(cols['traj_id'][e])}), sample {row - int(offsets[e])}"
        )

    def check_values(self, fields: Sequence[str] | None = None) -> None:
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
        keys = list(self._index.arrays) if fields is None else list(fields)
        unknown = [k for k in keys if k not in self._index.arrays]
        if unknown:
            raise DatasetError(f"{self.path}: no array(s) {', '.join(unknown)}")
        if fields is None:
            self._check_table()
        n = self.num_samples
        starts = self._index.offsets[:-1]
        with _h5_errors(self.path):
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
        with _h5_errors(self.path):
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


def dataset_fingerprint(path: str | os.PathLike[str]) -> str:
    """SHA-256 hex digest of a dataset's content, for run directories to record.

    Covers the file attributes (except ``created`` and ``cadelac_version``, so re-collecting
    identical data gives the same digest), the episode table, the split and every array's
    name, shape, dtype and bytes. Hashing all bytes costs 0.3-0.7 s for the full
    290 MB dataset and, unlike a sample of rows, catches any edit.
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

    with _h5_errors(p), h5py.File(p, "r") as f:
        feed(FORMAT)
        for key in sorted(f.attrs):
            if key not in _UNHASHED_FILE_ATTRS:
                v = f.attrs[key]
                feed(key, v.tolist() if isinstance(v, np.ndarray) else _py(v))
        for group in ("episodes", "split", "data"):
            if group in f:
                feed(group)
                feed_group(f[group])
    return h.hexdigest()


# --------------------------------------------------------------------------- writing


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
    _check_episodes(episodes, file_attrs, str(p))
    split = None
    if (train_envs is None) != (val_envs is None):
        raise DatasetError(f"{p}: give both train_envs and val_envs, or neither")
    if train_envs is not None and val_envs is not None:
        split = (_env_array(train_envs, "train_envs"), _env_array(val_envs, "val_envs"))
        _check_split(*split, {ep.env_id for ep in episodes}, str(p), exact=False)
    tmp = _tmp_name(p)
    with _write_errors(p, "free some space and run it again"):
        p.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_tmp(p.parent, p.name)
        with _removing_on_error(tmp):
            _write_file(tmp, file_attrs, episodes, split)
            _commit(tmp, p, synced=True)
    return p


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
        _remove_stale_tmp(self.final_path.parent, self.final_path.name)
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
        tmp = _tmp_name(meta)
        with _write_errors(meta, "free some space and run it again"):
            self.partial_dir.mkdir(parents=True)
            with _removing_on_error(tmp):
                tmp.write_text(json.dumps(file_attrs.to_json_dict(), indent=2, sort_keys=True))
                _commit(tmp, meta)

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
        _remove_stale_tmp(self.partial_dir)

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
        _check_episodes(episodes, self.attrs, where)
        wrong = sorted({ep.env_id for ep in episodes} - {env_id})
        if wrong:
            raise DatasetError(f"{where}: episodes of env(s) {wrong} passed to write_env")
        shard = self._shard_path(env_id)
        if shard.exists():
            raise DatasetError(f"{where}: already written to {shard.name}")
        if not self.partial_dir.is_dir():
            raise DatasetError(f"{self.partial_dir} is gone; was the dataset finalized?")
        tmp = _tmp_name(shard)
        with _write_errors(shard, _RESUME_HINT), _removing_on_error(tmp):
            _write_file(tmp, self.attrs, episodes, None)
            _commit(tmp, shard, synced=True)
        return shard

    def finalize(self, train_envs: Iterable[int], val_envs: Iterable[int]) -> Path:
        """Merge the shards into the final file with the given split; return its path.

        Every written env must be in exactly one of ``train_envs`` / ``val_envs``.
        """
        done = sorted(self.completed_envs())
        if not done:
            raise DatasetError(f"{self.partial_dir}: no environment has been written")
        train = _env_array(train_envs, "train_envs")
        val = _env_array(val_envs, "val_envs")
        _check_split(train, val, set(done), str(self.final_path), exact=True)
        shards = [self._shard_path(env) for env in done]

        # Pass 1: the small episode tables, and the shape every /data array will have.
        tables: list[dict[str, np.ndarray]] = []
        arrays: dict[str, tuple[int, ...]] | None = None
        for shard in shards:
            with _h5_errors(shard), h5py.File(shard, "r") as src:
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

        tmp = _tmp_name(self.final_path)
        with _write_errors(self.final_path, _RESUME_HINT), _removing_on_error(tmp):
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
            with _h5_create(tmp) as (dst, sink):
                _write_root_attrs(dst, self.attrs)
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
                    with _h5_errors(shard), h5py.File(shard, "r") as src:
                        for key, ds in out.items():
                            ds[int(a) : int(b)] = src["data"][key][()]
                _write_split(dst, train, val)
            validate_dataset(tmp)
            _commit(tmp, self.final_path, synced=True)
        shutil.rmtree(self.partial_dir)
        return self.final_path


def _inspect_shard(f: h5py.File, path: Path) -> _Index:
    # A shard is a dataset without a split; check it as a log so the split is not required.
    attrs = f.attrs
    if _py(attrs.get("kind")) != "dataset":
        raise DatasetError(f"{path}: not a dataset shard")
    return _inspect(f, path, require_split=False)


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
