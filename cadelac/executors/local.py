"""The executors of one machine: ``inline`` (this process) and ``process`` (a process pool)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from typing import Any

from cadelac.executors.base import POLL_S, Executor, ResultFn, TaskFn
from cadelac.executors.registry import register_executor
from cadelac.executors.worker import WORKER_ENV, install_shared, run_pooled
from cadelac.procs import WorkerDiedError, deferred_interrupts, worker_pool


def available_cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


@register_executor("inline")
class InlineExecutor(Executor):
    """Every task in this process, one after another (for debugging: breakpoints, profilers,
    plain tracebacks). Nothing is retried: a crash here is this process's."""

    name = "inline"

    @property
    def slots(self) -> int:
        return 1

    @property
    def description(self) -> str:
        return "inline (this process)"

    def map(
        self,
        fn: TaskFn,
        tasks: Sequence[tuple[Any, ...]],
        on_result: ResultFn,
        *,
        shared: Any = None,
    ) -> None:
        for i, args in enumerate(tasks):
            on_result(i, fn(shared, *args))


@register_executor("process")
class ProcessExecutor(Executor):
    """A pool of spawned processes on this machine (:func:`cadelac.procs.worker_pool`):
    workers ignore Ctrl-C, die with this process and start single-threaded
    (:data:`~cadelac.executors.worker.WORKER_ENV`). With one worker, or one task, the tasks
    run in this process, as ``inline``.

    A worker that dies breaks the whole pool (``concurrent.futures``): the unfinished tasks
    are then run again in a new pool, at most ``retries`` times.
    """

    name = "process"

    @property
    def slots(self) -> int:
        return self.workers if self.workers is not None else available_cores()

    @property
    def description(self) -> str:
        n = self.slots
        return "this process" if n == 1 else f"process pool, {n} workers"

    def map(
        self,
        fn: TaskFn,
        tasks: Sequence[tuple[Any, ...]],
        on_result: ResultFn,
        *,
        shared: Any = None,
    ) -> None:
        if self.slots <= 1 or len(tasks) <= 1:
            InlineExecutor().map(fn, tasks, on_result, shared=shared)
            return
        remaining = dict(enumerate(tasks))
        failures = 0
        while remaining:
            try:
                self._run_pool(fn, remaining, on_result, shared)
            except WorkerDiedError:
                failures += 1
                if failures > self.retries:
                    raise
                # The finished tasks were handed back; only the unfinished ones run again.

    def _run_pool(
        self,
        fn: TaskFn,
        remaining: dict[int, tuple[Any, ...]],
        on_result: ResultFn,
        shared: Any,
    ) -> None:
        n = min(self.slots, len(remaining))
        # Signals are acted on between waits only (see deferred_interrupts).
        with (
            worker_pool(n, install_shared, (shared,), env=WORKER_ENV) as pool,
            deferred_interrupts() as signals,
        ):
            pending: dict[Future[Any], int] = {
                pool.submit(run_pooled, fn, args): i for i, args in remaining.items()
            }
            while pending:
                done, _ = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    result = fut.result()
                    del remaining[i]
                    on_result(i, result)
                signals.check()
