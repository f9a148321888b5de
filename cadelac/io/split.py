"""The split of a dataset's environments into training and validation.

A split is a set of env ids, not of episodes: every episode of one payload is in the same
split, so validation measures generalisation to payloads training never saw.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

import numpy as np

from cadelac.errors import ConfigError, DatasetError
from cadelac.io.schema import UNLOADED_ENV_ID


def env_array(ids: Iterable[int], name: str) -> np.ndarray:
    a = np.asarray(list(ids), dtype=np.int64).reshape(-1)
    if np.unique(a).size != a.size:
        raise DatasetError(f"'{name}' lists an env id twice: {a.tolist()}")
    return np.sort(a)


def check_split(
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
