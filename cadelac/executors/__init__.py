"""Where ``collect``, ``eval`` and ``benchmark`` run their tasks: ``process`` (a local
process pool, the default), ``inline`` (this process, for debugging) or ``ray`` (a Ray
cluster or a local Ray instance; the optional ``ray`` extra).

    from cadelac.executors import make_executor
    with make_executor("ray", address="10.0.0.1:6379") as ex:
        evaluate(config, out_dir, executor=ex)

See :mod:`cadelac.executors.base` for the task model (pure tasks, results handed back to
the caller, bounded retries of tasks whose worker died).
"""

from cadelac.executors.base import DEFAULT_RETRIES, Executor
from cadelac.executors.registry import (
    DEFAULT_EXECUTOR,
    available_executors,
    executor_class,
    make_executor,
    register_executor,
)

__all__ = [
    "DEFAULT_EXECUTOR",
    "DEFAULT_RETRIES",
    "Executor",
    "available_executors",
    "executor_class",
    "make_executor",
    "register_executor",
]
