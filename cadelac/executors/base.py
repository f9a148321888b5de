"""The executor interface: run independent tasks somewhere, hand their results back here.

``collect`` (one task per payload environment), ``eval`` (one task per chunk of episodes)
and ``benchmark`` (every cell's episodes) describe their work as tasks ``fn(shared, *args)``
and leave *where* they run to an :class:`Executor`: this process (``inline``), a local
process pool (``process``, the default) or a Ray cluster (``ray``). A task must be a pure
function of its arguments (every random draw seeded from them), so that its result does
not depend on the executor, on the worker it ran on or on a retry: the outputs are the same
bit for bit whichever executor ran them.

The results come back to the calling thread, one ``on_result(index, result)`` call per
task in the order they finish; the caller stores them (workers never write results), so a
stopped run keeps every result already handed back. Ctrl-C and SIGTERM are acted on between
results only (:func:`cadelac.procs.deferred_interrupts`), and stop the running tasks.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any, ClassVar, Self

from cadelac.errors import ConfigError

TaskFn = Callable[..., Any]
"""``fn(shared, *args) -> result``: a module-level function (workers import it by name)."""

ResultFn = Callable[[int, Any], None]
"""``on_result(task index, result)``, called in the thread that called :meth:`Executor.map`."""

DEFAULT_RETRIES = 2
"""How many times a task whose worker died is run again before the run fails."""

MAX_RETRIES = 10
MAX_WORKERS = 1024

POLL_S = 0.1
"""How often an executor waiting for results looks at Ctrl-C/SIGTERM [s]."""


class Executor(ABC):
    """Where tasks run. Use as a (re-entrant) context manager: ``start`` on the first entry,
    ``stop`` on the last exit.

    Args:
        workers: tasks that run at once (``None``: the executor's own default).
        retries: times a task is run again when its *worker* died under it (killed, out of
            memory, a cluster node lost), 0..:data:`MAX_RETRIES`. A task that raised is not
            retried: it would raise again. The retry computes the same result, the task
            being a pure function of its arguments (its episodes' seeds among them).
    """

    name: ClassVar[str] = ""

    def __init__(self, workers: int | None = None, retries: int = DEFAULT_RETRIES) -> None:
        if workers is not None and (
            isinstance(workers, bool)
            or not isinstance(workers, int)
            or not 1 <= workers <= MAX_WORKERS
        ):
            raise ConfigError(f"workers must be an integer in 1..{MAX_WORKERS}, got {workers!r}")
        if (
            isinstance(retries, bool)
            or not isinstance(retries, int)
            or not 0 <= retries <= MAX_RETRIES
        ):
            raise ConfigError(f"retries must be an integer in 0..{MAX_RETRIES}, got {retries!r}")
        self.workers = workers
        self.retries = retries
        self._entered = 0

    def start(self) -> None:  # noqa: B027  (a default hook)
        """Acquire what tasks run on (a cluster connection); idempotent."""

    def stop(self) -> None:  # noqa: B027  (a default hook)
        """Release what :meth:`start` acquired; idempotent."""

    def __enter__(self) -> Self:
        # Re-entrant: a library call enters the executor its caller already entered (the
        # CLI starts it first, to fail fast), and only the outermost exit stops it.
        if self._entered == 0:
            self.start()
        self._entered += 1
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._entered -= 1
        if self._entered == 0:
            self.stop()

    @property
    def slots(self) -> int:
        """How many tasks can run at once (1: one after another)."""
        return self.workers or 1

    @property
    def description(self) -> str:
        """One line for a run's header, e.g. ``process pool, 2 workers``."""
        return f"{self.name}, {self.slots} worker{'s' if self.slots != 1 else ''}"

    @abstractmethod
    def map(
        self,
        fn: TaskFn,
        tasks: Sequence[tuple[Any, ...]],
        on_result: ResultFn,
        *,
        shared: Any = None,
    ) -> None:
        """Run ``fn(shared, *tasks[i])`` for every ``i``; ``on_result(i, result)`` for each.

        ``shared`` is sent to each worker once (a pool process's initializer, Ray's object
        store), not with every task: put the large common inputs there.

        Raises:
            KeyboardInterrupt: Ctrl-C or SIGTERM; the running tasks were stopped.
            WorkerDiedError: a task's worker died more than ``retries`` times.
            Exception: what a task raised (a :class:`~cadelac.errors.CadelacError` as is).
        """
