"""``ray``: tasks on a Ray cluster, or on a local Ray instance started for the run.

Ray is an optional extra (``pip install 'cadelac[ray]'``) and is imported only when a Ray
executor starts. The map's shared input (a trained run's weights, a scenario's episodes) is
put into Ray's object store once (``ray.put``) and every task gets a reference to it, so it
crosses the network once per node rather than once per task. Each task asks for one CPU;
workers run single-threaded (:data:`~cadelac.executors.worker.WORKER_ENV` is the job's
``runtime_env``). A task whose worker or node died is retried by Ray up to ``retries``
times (``max_retries``; exceptions a task raises are not retried).

Every node of a cluster must run the same cadelac, Python and Ray versions as the client:
tasks name their functions by module (``cadelac.evaluate.runner._run_chunk``), which each
worker imports from its own installation.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import socket
import sys
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar

from cadelac.errors import CadelacError, ConfigError
from cadelac.executors.base import DEFAULT_RETRIES, POLL_S, Executor, ResultFn, TaskFn
from cadelac.executors.registry import register_executor
from cadelac.executors.worker import WORKER_ENV, run_remote
from cadelac.procs import WorkerDiedError, deferred_interrupts

CONNECT_TIMEOUT_S = 3.0
"""How long the reachability check of ``--ray-address`` waits for a TCP connection [s]."""

RAY_INSTALL_HINT = "pip install 'cadelac[ray]'"

_ADDRESS_RE = re.compile(
    r"^(?:(?P<scheme>ray)://)?(?P<host>\[[^\]]+\]|[^:/\s]+):(?P<port>\d{1,5})$"
)


def parse_address(address: str) -> tuple[str, int] | None:
    """``HOST:PORT`` or ``ray://HOST:PORT`` to (host, port); ``None`` for ``auto``.

    Raises:
        ConfigError: any other form, or a port outside 1..65535.
    """
    if address == "auto":
        return None
    m = _ADDRESS_RE.match(address)
    if not m:
        raise ConfigError(
            f"--ray-address must be HOST:PORT, ray://HOST:PORT or auto, got {address!r}"
        )
    port = int(m.group("port"))
    if not 1 <= port <= 65535:
        raise ConfigError(f"--ray-address port must be in 1..65535, got {port}")
    return m.group("host").strip("[]"), port


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Fail fast on an address nobody listens at (Ray itself would retry for minutes).

    Raises:
        ConfigError: the host does not resolve or refuses / drops the connection.
    """
    target = parse_address(address)
    if target is None:
        return
    host, port = target
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as e:
        reason = e.strerror or e.__class__.__name__
        if isinstance(e, TimeoutError | socket.timeout):
            reason = f"no answer within {timeout:g} s"
        raise ConfigError(
            f"cannot reach a Ray cluster at {address} ({reason}): start one with "
            "`ray start --head` on its head node, or leave out --ray-address for a local "
            "Ray instance"
        ) from None


@contextlib.contextmanager
def _stderr_discarded() -> Iterator[None]:
    """File descriptor 2 to /dev/null within the block: Ray's C++ core logs every failed
    attempt to reach a cluster there (a screenful for a wrong address, whatever the log
    level), and a failure is reported as one line by the caller instead."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            f"the ray executor needs Ray, which is not installed: {RAY_INSTALL_HINT}"
        ) from None
    return ray


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else exc.__class__.__name__


@register_executor("ray")
class RayExecutor(Executor):
    """Tasks as Ray tasks (one CPU each).

    Args:
        address: a running cluster (``HOST:PORT`` of its head, as ``ray start --head``
            prints; ``ray://HOST:PORT`` for Ray Client; ``auto`` for the cluster this
            machine belongs to). ``None`` starts a local instance with ``workers`` CPUs
            (default: every core) for the run, and stops it at the end.
        workers: tasks in flight at once (default: the cluster's CPUs).

    A Ray session that is already running in this process (``ray.init`` called before, e.g.
    by a notebook or a test session) is used as it is and left running; an ``address`` must
    then be that session's.
    """

    name = "ray"
    OPTIONS: ClassVar[tuple[str, ...]] = ("address",)

    def __init__(
        self,
        workers: int | None = None,
        retries: int = DEFAULT_RETRIES,
        address: str | None = None,
    ) -> None:
        super().__init__(workers, retries)
        if address is not None:
            if not isinstance(address, str) or not address.strip():
                raise ConfigError(f"--ray-address must be a non-empty string, got {address!r}")
            address = address.strip()
            parse_address(address)  # the form, before anything starts
        self.address = address
        self._ray: Any = None
        self._owned = False

    def start(self) -> None:
        if self._ray is not None:
            return
        ray = _import_ray()
        if ray.is_initialized() and self.address not in (None, "auto"):
            # Connected already (a notebook, a test session): only to the same cluster.
            check_reachable(self.address)
            current = ray.get_runtime_context().gcs_address
            if current != self.address:
                raise ConfigError(
                    f"this process is already connected to the Ray cluster at {current}; "
                    f"it cannot also use {self.address}"
                )
        if not ray.is_initialized():
            if self.address is not None:
                check_reachable(self.address)
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "logging_level": logging.ERROR,
                "configure_logging": True,
                "runtime_env": {"env_vars": dict(WORKER_ENV)},
            }
            if self.address is None:
                kwargs["address"] = "local"
                if self.workers is not None:
                    kwargs["num_cpus"] = self.workers
            else:
                kwargs["address"] = self.address
            try:
                with _stderr_discarded():
                    ray.init(**kwargs)
            except (ConnectionError, RuntimeError, ValueError, TimeoutError, OSError) as e:
                where = self.address or "a local Ray instance"
                raise ConfigError(f"cannot start Ray on {where}: {_one_line(e)}") from None
            self._owned = True
        self._ray = ray

    def stop(self) -> None:
        if self._ray is not None and self._owned:
            with contextlib.suppress(Exception):
                self._ray.shutdown()
        self._ray, self._owned = None, False

    @property
    def slots(self) -> int:
        if self.workers is not None:
            return self.workers
        if self._ray is None:
            return 1
        cpus = self._ray.cluster_resources().get("CPU", 1)
        return max(1, int(cpus))

    @property
    def description(self) -> str:
        where = self.address or "a local instance"
        return f"ray on {where}, {self.slots} task{'s' if self.slots != 1 else ''} at once"

    def map(
        self,
        fn: TaskFn,
        tasks: Sequence[tuple[Any, ...]],
        on_result: ResultFn,
        *,
        shared: Any = None,
    ) -> None:
        if not tasks:
            return
        self.start()
        ray = self._ray
        from ray.exceptions import RayError, RayTaskError

        remote = ray.remote(num_cpus=1, max_retries=self.retries, retry_exceptions=False)(
            run_remote
        )
        shared_ref = ray.put(shared)  # once; each task gets the reference
        queue = list(enumerate(tasks))
        queue.reverse()  # pop() from the end submits in task order
        limit = self.slots
        pending: dict[Any, int] = {}
        try:
            with deferred_interrupts() as signals:
                while queue or pending:
                    while queue and len(pending) < limit:
                        i, args = queue.pop()
                        pending[remote.remote(fn, shared_ref, *args)] = i
                    done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
                    for ref in done:
                        i = pending.pop(ref)
                        try:
                            result = ray.get(ref)
                        except RayTaskError as e:
                            cause = getattr(e, "cause", None)
                            if isinstance(cause, CadelacError):
                                raise cause from None
                            raise e.as_instanceof_cause() from None
                        except RayError as e:
                            raise WorkerDiedError(
                                f"a Ray task failed {self.retries + 1} time(s): {_one_line(e)}"
                            ) from None
                        on_result(i, result)
                    signals.check()
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
