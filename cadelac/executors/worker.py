"""What runs inside an executor's worker: its thread settings, its shared inputs, one task.

Every worker, a pool process or a Ray worker, runs tasks single-threaded: one task per core
is the parallelism, and intra-op threads would only fight over the cores (and make a
task's speed depend on its neighbours). :data:`WORKER_ENV` is set before the numerical
libraries load where the executor can (a pool process's initializer, a Ray worker's
``runtime_env``); :func:`configure_worker` applies it again in the task, and caps torch's
intra-op threads if torch is already loaded (the learned policy caps them itself when it
loads torch, in every executor alike).

A task is ``fn(shared, *args)``: ``shared`` is the input common to every task of one
:meth:`~cadelac.executors.base.Executor.map` (a configuration, the scenario's episodes, a
trained run's weights), sent to each worker once, not with every task.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

WORKER_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
}
"""Environment of every worker: one OpenMP / BLAS thread."""

_UNSET = object()
_shared: Any = _UNSET


def configure_worker() -> None:
    """Single-thread settings of a worker (idempotent; cheap enough to call per task)."""
    for key, value in WORKER_ENV.items():
        os.environ[key] = value
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def install_shared(value: Any) -> None:
    """Pool-process initializer part: keep the map's shared input for its tasks."""
    global _shared
    configure_worker()
    _shared = value


def run_pooled(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    """A task in a pool process: ``fn`` on the shared input :func:`install_shared` kept."""
    if _shared is _UNSET:  # a programming error: the pool was made without its initializer
        raise RuntimeError("pool worker has no shared input (install_shared was not run)")
    configure_worker()
    return fn(_shared, *args)


def run_remote(fn: Callable[..., Any], shared: Any, *args: Any) -> Any:
    """A task in a Ray worker (``shared`` arrives resolved from the object store)."""
    configure_worker()
    return fn(shared, *args)
