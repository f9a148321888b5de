"""HDF5 dataset schema, version 1: what a file holds and what each field means.

One file holds file-level attributes (:class:`DatasetAttrs`: robot, control period ``dt``
[s], joint names, the resolved config, seed, kind), an episode table ``/episodes`` (one row
per episode, named ``e003_t017`` for env 3, trajectory 17, with its payload, seed, initial
state, reference coefficients and row offsets), the per-sample arrays ``/data/<field>`` of
all episodes concatenated along time, and, for collected datasets, the env split ``/split``.
The layout, dtypes and units are specified in ``docs/dataset_format.md``.

The layout is columnar (like LeRobot's frames + episode index) rather than one HDF5 group
per episode: a dataset of a million samples has thousands of episodes, and as many small
HDF5 objects make validation, loading and merging slow; columns keep them to a few reads.

Where the rest lives: :mod:`cadelac.io.episode` (one episode in memory),
:mod:`cadelac.io.writer` (episode logs), :mod:`cadelac.io.builder` (collected datasets,
sharded), :mod:`cadelac.io.validation` and :mod:`cadelac.io.reader` (reading),
:mod:`cadelac.io.split`, :mod:`cadelac.io.fingerprint`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Literal

import h5py
import numpy as np

from cadelac import __version__
from cadelac.errors import DatasetError
from cadelac.io.hdf5 import py_value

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

UNLOADED_ENV_ID = 0
"""By convention env 0 carries no payload; :func:`split_envs` always puts it in train."""

AttrValue = bool | int | float | str | np.ndarray
SplitName = Literal["train", "val"]


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def episode_name(env_id: int, traj_id: int) -> str:
    """Group name of an episode: ``e003_t017`` for env 3, trajectory 17."""
    return f"e{env_id:03d}_t{traj_id:03d}"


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

    def to_h5_attrs(self) -> dict[str, Any]:
        d = self.to_json_dict()
        d["config"] = self.config_json()
        return d

    @classmethod
    def from_h5_attrs(cls, attrs: h5py.AttributeManager, where: str) -> DatasetAttrs:
        """Parse and check the file attributes; ``where`` prefixes every message."""
        fmt = py_value(attrs["format"]) if "format" in attrs else None
        if fmt != FORMAT:
            raise DatasetError(
                f"{where}: not a cadelac dataset (attribute 'format' is {fmt!r}, "
                f"expected {FORMAT!r})"
            )
        if "schema_version" not in attrs:
            raise DatasetError(f"{where}: missing file attribute 'schema_version'")
        version = py_value(attrs["schema_version"])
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
            config = json.loads(py_value(attrs["config"]))
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{where}: file attribute 'config' is not valid JSON: {e}") from e
        joint_names = attrs["joint_names"]
        if not isinstance(joint_names, np.ndarray) or joint_names.ndim != 1:
            raise DatasetError(f"{where}: file attribute 'joint_names' must be a list of strings")
        try:
            return cls(
                robot=str(py_value(attrs["robot"])),
                dt=float(py_value(attrs["dt"])),
                joint_names=tuple(str(py_value(n)) for n in joint_names),
                config=config,
                seed=int(py_value(attrs["seed"])),
                kind=str(py_value(attrs["kind"])),
                cadelac_version=str(py_value(attrs["cadelac_version"])),
                created=str(py_value(attrs["created"])),
                schema_version=version,
            )
        except DatasetError as e:
            raise DatasetError(f"{where}: {e}") from e
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{where}: malformed file attribute: {e}") from e
