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


def half_sent_result(marker: str) -> None:
    """Writes the first bytes of a result message to the pool's result pipe, then waits:
    what a worker SIGKILLed in the middle of sending a large result leaves behind. The
    pool's manager thread then waits in ``recv`` for the rest of the message."""
    import struct
    import sys
    import time

    frame = sys._getframe()
    while frame is not None and frame.f_code.co_name != "_process_worker":
        frame = frame.f_back
    assert frame is not None, "not running in a concurrent.futures worker"
    writer = frame.f_locals["result_queue"]._writer
    # A header announcing 1 MiB (multiprocessing.connection's framing), then 10 bytes of it.
    os.write(writer.fileno(), struct.pack("!i", 1 << 20) + b"x" * 10)
    Path(marker).touch()
    time.sleep(600)
