"""The Ray executor against the process pool: the same results, bit for bit (a local Ray
instance of 2 CPUs, shared by the session: see conftest's ``ray_local``)."""

from __future__ import annotations

import json
from pathlib import Path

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
