"""Module-level tasks for the executor tests (pool workers import them by name)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def draw(shared: dict[str, int], seed: int) -> list[float]:
    """A seeded computation: the result depends only on (shared, seed)."""
    rng = np.random.default_rng(np.random.SeedSequence(shared["base"], spawn_key=(seed,)))
    return rng.normal(size=4).tolist()


def die_once(shared: dict[str, str], seed: int) -> list[float]:
    """Kills its worker the first time task ``seed`` runs (a marker file remembers), then
    computes as :func:`draw`: what a node lost mid-task looks like to the executor."""
    marker = Path(shared["dir"]) / f"ran_{seed}"
    if seed == 1 and not marker.exists():
        marker.touch()
        os._exit(1)
    return draw({"base": 5}, seed)


def always_die(shared: object, seed: int) -> None:
    os._exit(1)


def worker_env(shared: object, _: int) -> dict[str, str | None]:
    return {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


def fail_with(shared: object, _: int) -> None:
    from cadelac.errors import ConfigError

    raise ConfigError("a task's own error")
