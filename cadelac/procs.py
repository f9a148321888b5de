"""Worker processes that never outlive their command, and SIGTERM handled like Ctrl-C.

``collect`` and ``eval`` run their work in a pool of spawned processes. However the parent
ends, its workers must end with it, or they keep a core busy (and hold files open) with no
one left to read their results:

* **Ctrl-C** in a terminal sends SIGINT to the whole foreground process group. Workers
  ignore it: the parent alone decides how to stop, and a worker's ``KeyboardInterrupt``
  traceback would bury the one-line message. Workers are even started with SIGINT blocked,
  so that a Ctrl-C during their start-up (imports) cannot reach them either. The parent
  then stops its workers itself (:func:`worker_pool`).
* **SIGTERM** (``kill PID``, a batch scheduler's stop) is turned into ``KeyboardInterrupt``
  in the parent (:func:`terminate_as_interrupt`), so it stops as cleanly as Ctrl-C and keeps
  the finished work.
* Either signal is acted on only at points where stopping is clean (:func:`deferred_interrupts`):
  never in the middle of writing a finished result, nor inside the pool's own locking.
* **SIGKILL** or a crash leaves the parent no chance to act. On Linux each worker asks the
  kernel to SIGKILL it when its parent dies (``prctl(PR_SET_PDEATHSIG)``); on every
  platform, and as a fallback, a watchdog thread in each worker exits it once its parent
  process is gone. Workers hold no files of their own (the parent writes all results), so
  killing one loses at most the item it was working on.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from types import FrameType

from cadelac.errors import CadelacError

PR_SET_PDEATHSIG = 1
"""``prctl`` option (linux/prctl.h): the signal a process gets when its parent dies."""

WATCHDOG_PERIOD_S = 0.25
"""How often a worker's fallback watchdog checks that its parent is still alive."""

KILL_JOIN_TIMEOUT_S = 5.0
"""How long the parent waits for a killed worker to be reaped."""


class WorkerDiedError(CadelacError):
    """A pool worker died under the pool (killed from outside, out of memory)."""


def _set_parent_death_signal() -> bool:
    """Ask the Linux kernel to SIGKILL this process when its parent exits; False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int) -> None:
    # getppid() changes (to init or a subreaper) once the parent is gone.
    while os.getppid() == parent_pid:
        time.sleep(WATCHDOG_PERIOD_S)
    os._exit(1)  # no cleanup to run: the results this worker held have no reader any more


def worker_init(
    parent_pid: int,
    setup: Callable[..., None] | None = None,
    setup_args: tuple[object, ...] = (),
) -> None:
    """Initializer of every pool worker: ignore Ctrl-C and die with the parent.

    Args:
        parent_pid: the process that started the pool. A worker whose parent already died
            before this ran (so the death signal would never come) exits at once.
        setup: then called as ``setup(*setup_args)`` (e.g. to keep an input every task
            shares: it is pickled once per worker, not once per task).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The worker was started with SIGINT blocked (see _Pool); ignored now, it may be unblocked
    # (a Ctrl-C that arrived meanwhile is discarded).
    with contextlib.suppress(AttributeError, OSError):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _set_parent_death_signal()
    if os.getppid() != parent_pid:
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="cadelac-parent-watchdog", daemon=True
    ).start()
    if setup is not None:
        setup(*setup_args)


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread; a child started meanwhile inherits the mask."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        # A SIGINT that arrived meanwhile stays pending and is delivered here: not lost.
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def _environment(env: Mapping[str, str]) -> Iterator[None]:
    """``os.environ`` updated with ``env`` within the block (a child started meanwhile
    inherits it from its first instruction, before any library reads it)."""
    before = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _Pool(ProcessPoolExecutor):
    """A spawn-context pool whose workers start with SIGINT blocked (see the module doc)
    and with :attr:`worker_env` in their environment."""

    worker_env: Mapping[str, str] = {}

    def _spawn_process(self) -> None:
        # ProcessPoolExecutor starts its workers here (a private hook of CPython 3.11+);
        # were it renamed, workers would only lose the start-up window's protection.
        with _sigint_blocked(), _environment(self.worker_env):
            super()._spawn_process()  # type: ignore[misc]


def kill_workers(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool`` now: SIGKILL its workers, then drop the queued work.

    For an interrupted parent: waiting for the running items would delay the stop by as
    long as an item takes, and their results would be thrown away anyway. The workers are
    killed and reaped *before* the pool is shut down: a shutdown first would have the pool
    send stop requests down a queue that the dying workers no longer read (a traceback from
    the pool's feeder thread).

    A worker killed while it was sending a result leaves part of the message in the result
    pipe, and the pool's manager thread waits in ``recv`` for the rest, forever: the
    interpreter's exit joins that thread, so the command would hang after its "interrupted"
    line. Once the workers are dead this process holds the pipe's only write end; closing it
    turns the wait into an end of file, which the manager handles as a broken pool.
    """
    processes = list((getattr(pool, "_processes", None) or {}).values())
    result_queue = getattr(pool, "_result_queue", None)
    for p in processes:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.kill()
    for p in processes:
        with contextlib.suppress(OSError, ValueError, AssertionError, AttributeError):
            p.join(KILL_JOIN_TIMEOUT_S)
    with contextlib.suppress(OSError, AttributeError):
        result_queue._writer.close()  # type: ignore[union-attr]
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    if isinstance(manager, threading.Thread):
        # It notices the dead workers and cleans up; joined here so that the interpreter's
        # exit does not wait on it.
        manager.join(KILL_JOIN_TIMEOUT_S)


@contextlib.contextmanager
def worker_pool(
    max_workers: int,
    setup: Callable[..., None] | None = None,
    setup_args: tuple[object, ...] = (),
    env: Mapping[str, str] | None = None,
) -> Iterator[ProcessPoolExecutor]:
    """A process pool whose workers end with this process, however it ends.

    Workers are spawned (not forked: the parent may hold threads, e.g. a progress display,
    whose locks a fork would copy), ignore SIGINT and die with their parent (module doc).
    Leaving the block normally waits for the submitted work; leaving it by an exception
    (``KeyboardInterrupt`` included) kills the workers at once and re-raises. A worker that
    died under the pool (``BrokenProcessPool``) becomes :class:`WorkerDiedError`.

    Submit work from the thread that entered the block: on Linux a worker's death signal
    follows the *thread* that started it, and the pool starts workers on submit.
    ``setup(*setup_args)`` runs in each worker once it is protected (:func:`worker_init`);
    ``env`` is added to the environment each worker starts with.
    """
    pool = _Pool(
        max_workers=max_workers,
        mp_context=mp.get_context("spawn"),
        initializer=worker_init,
        initargs=(os.getpid(), setup, setup_args),
    )
    pool.worker_env = dict(env or {})
    try:
        yield pool
    except BrokenProcessPool:
        kill_workers(pool)
        raise WorkerDiedError(
            "a worker process died unexpectedly (killed from outside, or out of memory?)"
        ) from None
    except BaseException:
        kill_workers(pool)
        raise
    pool.shutdown(wait=True)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same clean stop handles both."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated(f"stopped by signal {signal.Signals(signum).name}")


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` (a ``KeyboardInterrupt``).

    Installed only in the main thread (Python runs signal handlers there) and only over the
    default action, so a handler the application installed itself is left alone.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


class HeldSignals:
    """The SIGINT/SIGTERM that arrived inside a :func:`deferred_interrupts` block."""

    def __init__(self, previous: dict[signal.Signals, signal._HANDLER]) -> None:
        self.previous = previous
        self.signum: int | None = None

    def hold(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum

    def restore(self) -> None:
        for s, h in self.previous.items():
            signal.signal(s, h)

    def check(self) -> None:
        """Act on a held signal now, as the handler before the block would have."""
        if self.signum is None:
            return
        signum, self.signum = self.signum, None
        self.restore()
        handler = self.previous[signal.Signals(signum)]
        if callable(handler):
            handler(signum, None)  # e.g. raises KeyboardInterrupt
        elif handler == signal.SIG_DFL:
            os.kill(os.getpid(), signum)  # the default action (terminate), now


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[HeldSignals]:
    """Hold SIGINT and SIGTERM within the block; act on them where the code chooses.

    Inside the block a signal only records itself. :meth:`HeldSignals.check` acts on it at
    a point of the caller's choosing; one still held when the block ends is acted on then
    (unless the block raised: that exception wins). Why: an exception raised at an
    arbitrary point in the main thread can land inside HDF5's I/O callbacks (h5py turns it
    into a chain of ``SystemError`` tracebacks), inside a half-written result, or inside
    ``concurrent.futures`` while it holds a lock its manager thread then waits on forever.
    Only the main thread installs handlers; elsewhere the block runs unprotected.
    """
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    held = HeldSignals(previous)  # type: ignore[arg-type]
    # Not the main thread, or a handler not set from Python (None): leave the signals alone.
    if threading.current_thread() is not threading.main_thread() or any(
        h is None for h in previous.values()
    ):
        yield held
        return
    for s in previous:
        signal.signal(s, held.hold)
    try:
        yield held
    finally:
        held.restore()
    held.check()
