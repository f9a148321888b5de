"""Files every command reads and writes.

* :mod:`~cadelac.io.schema` — the HDF5 dataset layout: constants, :class:`DatasetAttrs`;
* :mod:`~cadelac.io.episode` — one episode in memory, :class:`EpisodeRecord`;
* :mod:`~cadelac.io.writer` — :func:`write_log` (episode logs of ``eval`` and ``deploy``);
* :mod:`~cadelac.io.builder` — :class:`DatasetBuilder` (collected datasets, sharded, resumable);
* :mod:`~cadelac.io.validation`, :mod:`~cadelac.io.reader` — :func:`validate_dataset`,
  :func:`open_dataset`, :class:`Dataset`;
* :mod:`~cadelac.io.split`, :mod:`~cadelac.io.fingerprint` — env splits and content digests;
* :mod:`~cadelac.io.atomic` — the one atomic-file helper every writer uses;
  :mod:`~cadelac.io.hdf5` — HDF5 plumbing (full-disk-safe file object, error lines);
* :mod:`~cadelac.io.rundir` — run directories; :mod:`~cadelac.io.paths` — output checks.
"""

from cadelac.io.builder import DatasetBuilder
from cadelac.io.episode import EpisodeRecord
from cadelac.io.fingerprint import dataset_fingerprint
from cadelac.io.reader import Dataset, EpisodeArrays, open_dataset
from cadelac.io.rundir import RunDir, diff_configs
from cadelac.io.schema import (
    ARRAY_DTYPE,
    FORMAT,
    KINDS,
    REQUIRED_ARRAYS,
    SCHEMA_VERSION,
    TIME_DTYPE,
    UNLOADED_ENV_ID,
    DatasetAttrs,
    episode_name,
)
from cadelac.io.split import split_envs
from cadelac.io.validation import validate_dataset
from cadelac.io.writer import write_log

__all__ = [
    "ARRAY_DTYPE",
    "FORMAT",
    "KINDS",
    "REQUIRED_ARRAYS",
    "SCHEMA_VERSION",
    "TIME_DTYPE",
    "UNLOADED_ENV_ID",
    "Dataset",
    "DatasetAttrs",
    "DatasetBuilder",
    "EpisodeArrays",
    "EpisodeRecord",
    "RunDir",
    "dataset_fingerprint",
    "diff_configs",
    "episode_name",
    "open_dataset",
    "split_envs",
    "validate_dataset",
    "write_log",
]
