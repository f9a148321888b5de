"""The Ray executor against the process pool: the same results, bit for bit (a local Ray
instance of 2 CPUs, shared by the session: see conftest's ``ray_local``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import executor_tasks as tasks
import pytest

from cadelac.benchmark import expand, load_spec, run_benchmark
from cadelac.benchmark.runner import cell_dir
from cadelac.executors import make_executor
from cadelac.results import RESULTS_FILE

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "bench" / "specs" / "tiny.yaml"


def test_process_and_ray_give_identical_eval_results(ray_local: object, tmp_path: Path) -> None:
    cells = expand(load_spec(TINY))
    outs = {}
    for name in ("process", "ray"):
        out = tmp_path / name
        with make_executor(name, workers=2) as ex:
            run_benchmark(cells, out, ex, figures=False)
        outs[name] = out
    for cell in cells:
        a, b = (json.loads((cell_dir(outs[n], cell) / RESULTS_FILE).read_text()) for n in outs)
        assert a["aggregate"]["episodes"] == 4
        assert a["aggregate"] == b["aggregate"], cell.label
        assert a["episodes"] == b["episodes"], cell.label  # every episode's metrics
        assert a["intervals"] == b["intervals"], cell.label
    assert ray_local.is_initialized()  # type: ignore[attr-defined]  # left running: shared


@pytest.mark.slow
def test_ray_retries_a_task_whose_worker_died_with_the_same_result(
    ray_local: object, tmp_path: Path
) -> None:
    def run(fn: Any, shared: Any, retries: int = 2) -> dict[int, Any]:
        got: dict[int, Any] = {}
        with make_executor("ray", workers=2, retries=retries) as ex:
            ex.map(fn, [(s,) for s in range(4)], got.__setitem__, shared=shared)
        return got

    clean = run(tasks.draw, {"base": 5})
    assert run(tasks.die_once, {"dir": str(tmp_path)}) == clean
    assert (tmp_path / "ran_1").exists()
    from cadelac.procs import WorkerDiedError

    with pytest.raises(WorkerDiedError, match="failed 1 time"):
        run(tasks.always_die, None, retries=0)


@pytest.mark.slow
def test_collect_on_ray_writes_the_same_dataset_as_the_pool(
    ray_local: object, tmp_path: Path
) -> None:
    from cadelac.collect import CollectConfig, collect
    from cadelac.io import dataset_fingerprint

    cfg = CollectConfig(envs=2, trajs=2, duration=0.5, seed=3)
    paths = {}
    for name in ("process", "ray"):
        paths[name] = tmp_path / f"{name}.h5"
        collect(cfg, paths[name], executor=make_executor(name, workers=2))
    assert dataset_fingerprint(paths["process"]) == dataset_fingerprint(paths["ray"])
