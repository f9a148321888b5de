"""The executor registry, the inline and process executors, retries, worker settings, and
the Ray executor's checks that need no Ray instance."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import executor_tasks as tasks
import pytest

from cadelac.errors import ConfigError
from cadelac.executors import available_executors, make_executor
from cadelac.procs import WorkerDiedError, worker_pool

ROOT = Path(__file__).resolve().parents[2]


def run(name: str, fn: Any, n: int, shared: Any, **kw: Any) -> dict[int, Any]:
    got: dict[int, Any] = {}

    def keep(i: int, r: Any) -> None:
        assert i not in got, f"task {i} handed back twice"
        got[i] = r

    with make_executor(name, **kw) as ex:
        ex.map(fn, [(s,) for s in range(n)], keep, shared=shared)
    return got


def test_registry_has_the_three_and_refuses_others() -> None:
    assert available_executors() == ["inline", "process", "ray"]
    with pytest.raises(
        ConfigError, match=r"unknown executor 'dask'; available: inline, process, ray"
    ):
        make_executor("dask")
    with pytest.raises(ConfigError, match="takes no address"):
        make_executor("process", address="127.0.0.1:6379")
    with pytest.raises(ConfigError, match="workers"):
        make_executor("process", workers=0)
    with pytest.raises(ConfigError, match="retries"):
        make_executor("process", retries=-1)


def test_importing_cadelac_does_not_import_ray() -> None:
    code = (
        "import sys, cadelac, cadelac.executors, cadelac.evaluate, cadelac.collect, "
        "cadelac.benchmark, cadelac_cli.main; "
        "from cadelac.executors import make_executor; make_executor('ray'); "
        "print('ray' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False", out.stderr


def test_inline_and_process_give_the_same_results() -> None:
    inline = run("inline", tasks.draw, 5, {"base": 11})
    pool = run("process", tasks.draw, 5, {"base": 11}, workers=2)
    assert sorted(inline) == list(range(5))
    assert pool == inline
    assert run("inline", tasks.draw, 5, {"base": 12}) != inline  # the shared input counts


def test_a_task_whose_worker_died_is_retried_with_the_same_result(tmp_path: Path) -> None:
    clean = run("inline", tasks.draw, 4, {"base": 5})
    retried = run("process", tasks.die_once, 4, {"dir": str(tmp_path)}, workers=2, retries=1)
    assert (tmp_path / "ran_1").exists()  # the first attempt did die
    assert retried == clean


def test_retries_are_bounded(tmp_path: Path) -> None:
    with pytest.raises(WorkerDiedError):
        run("process", tasks.die_once, 3, {"dir": str(tmp_path)}, workers=2, retries=0)
    start = time.monotonic()
    with pytest.raises(WorkerDiedError):
        run("process", tasks.always_die, 2, None, workers=2, retries=1)
    assert time.monotonic() - start < 60


def test_a_task_error_is_raised_as_is_and_not_retried() -> None:
    with pytest.raises(ConfigError, match="a task's own error"):
        run("process", tasks.fail_with, 2, None, workers=2)


def test_pool_workers_start_single_threaded() -> None:
    got = run("process", tasks.worker_env, 2, None, workers=2)
    assert all(v == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"} for v in got.values())


def test_workers_killed_mid_result_leave_no_thread_that_blocks_exit(tmp_path: Path) -> None:
    """Ctrl-C while a worker is sending a result: the worker is killed with part of the
    message in the pipe. The pool's manager thread must still end, or the interpreter's exit
    (which joins it) hangs after the "interrupted" message."""
    marker = tmp_path / "half_sent"
    with pytest.raises(KeyboardInterrupt), worker_pool(1) as pool:
        pool.submit(tasks.half_sent_result, str(marker))
        deadline = time.monotonic() + 60
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert marker.exists(), "the worker never started"
        manager = pool._executor_manager_thread  # type: ignore[attr-defined]
        result_queue = pool._result_queue  # type: ignore[attr-defined]
        time.sleep(0.2)  # the manager is now waiting in recv() for the rest
        raise KeyboardInterrupt
    try:
        assert manager is not None
        manager.join(10)
        assert not manager.is_alive(), "the pool's manager thread is stuck in recv()"
    finally:
        result_queue._writer.close()  # if it is stuck: free it, so this test process can exit


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("127.0.0.1:1", r"cannot reach a Ray cluster at 127\.0\.0\.1:1 \("),
        ("no-such-host.invalid:6379", "cannot reach a Ray cluster at no-such-host.invalid:6379"),
        ("http://x", "must be HOST:PORT"),
        ("10.0.0.1:70000", "port must be in 1..65535"),
    ],
)
def test_a_bad_ray_address_fails_fast_without_starting_ray(address: str, message: str) -> None:
    pytest.importorskip("ray")
    start = time.monotonic()
    with pytest.raises(ConfigError, match=message), make_executor("ray", address=address):
        pass
    assert time.monotonic() - start < 10
