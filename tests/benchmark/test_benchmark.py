"""``cadelac benchmark``: the same results on every executor, finished cells reused, an
interrupted run resumed with nothing lost or duplicated, bad input refused in one line."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest
from fault_support import finish, start_cli, wait_until
from typer.testing import CliRunner

import cadelac.benchmark.runner as runner_module
from cadelac.benchmark import expand, load_spec, run_benchmark
from cadelac.benchmark.runner import CELL_FILE, SUMMARY_FILE, cell_dir
from cadelac.evaluate.runner import PARTIAL_DIR
from cadelac.executors import make_executor
from cadelac.results import RESULTS_FILE
from cadelac_cli.main import app

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "bench" / "specs" / "tiny.yaml"


def results(out: Path, cells: list[Any]) -> dict[str, dict[str, Any]]:
    return {c.key: json.loads((cell_dir(out, c) / RESULTS_FILE).read_text()) for c in cells}


def same(a: dict[str, dict[str, Any]], b: dict[str, dict[str, Any]]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        for field in ("controller", "aggregate", "intervals", "episodes"):
            assert a[k][field] == b[k][field], (k, field)


@pytest.fixture(scope="module")
def tiny_inline(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("inline")
    with make_executor("inline") as ex:
        run_benchmark(expand(load_spec(TINY)), out, ex, figures=False)
    return out


def test_inline_and_process_give_the_same_results_and_a_rerun_runs_nothing(
    tiny_inline: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cells = expand(load_spec(TINY))
    with make_executor("process", workers=2) as ex:
        run_benchmark(cells, tmp_path, ex, figures=False)
    same(results(tiny_inline, cells), results(tmp_path, cells))
    assert {r["controller"] for r in results(tmp_path, cells).values()} == {"lqr", "nominal"}
    assert (tmp_path / "report" / "report.md").is_file()

    def no_eval(*a: Any, **k: Any) -> None:
        raise AssertionError("a finished cell was run again")

    monkeypatch.setattr(runner_module, "evaluate", no_eval)
    (tmp_path / "report" / "report.md").unlink()
    res = run_benchmark(cells, tmp_path, make_executor("process", workers=2), figures=False)
    assert [o.status for o in res.outcomes] == ["cached", "cached"]
    assert (tmp_path / "report" / "report.md").is_file()  # the report is written again
    summary = json.loads((tmp_path / SUMMARY_FILE).read_text())
    assert [c["status"] for c in summary["cells"]] == ["cached", "cached"]


def test_a_changed_cell_gets_its_own_directory_and_the_others_are_reused(
    tiny_inline: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(TINY.read_text().replace("- nominal", "- nominal\n  - oracle"))
    out = tmp_path / "out"
    ran: list[str] = []
    real = runner_module.evaluate

    def spy(config: Any, out_dir: Path, **kw: Any) -> Any:
        ran.append(config.controller)
        return real(config, out_dir, **kw)

    # The tiny run's finished cells, copied: only the new controller runs.
    import shutil

    shutil.copytree(tiny_inline / "cells", out / "cells")
    monkeypatch.setattr(runner_module, "evaluate", spy)
    run_benchmark(expand(load_spec(spec)), out, make_executor("inline"), figures=False)
    assert ran == ["oracle"]


LONG = """
seeds: [3]
controllers:
  - lqr
  - {label: lqr-again, controller: lqr}
scenarios:
  chirp: {envs: 3, trajs: 2, duration: 1.5}
"""


def test_a_killed_benchmark_resumes_with_nothing_lost_or_duplicated(tmp_path: Path) -> None:
    spec = tmp_path / "long.yaml"
    spec.write_text(LONG)
    cells = expand(load_spec(spec))
    reference = tmp_path / "reference"
    with make_executor("inline") as ex:
        run_benchmark(cells, reference, ex, figures=False)

    out = tmp_path / "cut"
    second = cell_dir(out, cells[1])
    proc = start_cli(
        ["benchmark", str(spec), "--out", str(out), "--executor", "inline", "--no-figures"],
        tmp_path,
    )
    # Killed (no chance to clean up) once the first cell is done and the second has begun.
    wait_until(
        proc,
        lambda: (
            (cell_dir(out, cells[0]) / CELL_FILE).exists()
            and any((second / PARTIAL_DIR).glob("ep_*.json"))
        ),
        timeout=120,
    )
    os.killpg(proc.pid, signal.SIGKILL)
    finish(proc)
    kept = len(list((second / PARTIAL_DIR).glob("ep_*.json")))
    assert 1 <= kept < 6 and not (second / RESULTS_FILE).exists()

    result = CliRunner().invoke(
        app, ["benchmark", str(spec), "--out", str(out), "--executor", "inline", "--no-figures"]
    )
    assert result.exit_code == 0, result.output
    assert "cached" in result.output  # the first cell
    same(results(reference, cells), results(out, cells))
    assert sorted(p.name for p in (out / "cells" / "chirp").iterdir()) == sorted(
        Path(c.dirname).name for c in cells
    )
    for r in results(out, cells).values():
        names = [e["name"] for e in r["episodes"]]
        assert len(names) == 6 == len(set(names))
    assert not (second / PARTIAL_DIR).exists()


def one_error_line(args: list[str]) -> str:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [x for x in result.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1, result.output
    return lines[0]


@pytest.mark.parametrize(
    ("extra", "spec_text", "message"),
    [
        (["--executor", "dask"], None, "unknown executor 'dask'; available: inline, process, ray"),
        (
            ["--executor", "ray", "--ray-address", "127.0.0.1:1"],
            None,
            "cannot reach a Ray cluster at 127.0.0.1:1",
        ),
        (["--ray-address", "127.0.0.1:1"], None, "--ray-address needs --executor ray"),
        (["--run", "bogus"], None, "--run takes NAME=PATH"),
        ([], "controllers: [lqr]\nscenarios: {chirp: {}}\nextra: 1\n", "unknown key 'extra'"),
        (
            [],
            "controllers: [cadelac]\nscenarios: {chirp: {}}\nruns: {main: /nonexistent/run}\n",
            "no run directory or checkpoint at /nonexistent/run",
        ),
        ([], "controllers: [lqr\n", "is not valid YAML"),
    ],
)
def test_bad_input_is_one_line_and_exit_2_and_writes_nothing(
    tmp_path: Path, extra: list[str], spec_text: str | None, message: str
) -> None:
    if "ray" in extra:
        pytest.importorskip("ray")
    spec = TINY
    if spec_text is not None:
        spec = tmp_path / "spec.yaml"
        spec.write_text(spec_text)
    out = tmp_path / "out"
    line = one_error_line(["benchmark", str(spec), "--out", str(out), *extra])
    assert message in line
    assert not out.exists()


@pytest.mark.parametrize("command", [["eval", "--controller", "lqr"], ["collect"]])
def test_eval_and_collect_refuse_a_bad_executor_in_one_line(
    tmp_path: Path, command: list[str]
) -> None:
    out = ["--out", str(tmp_path / "o.h5" if command == ["collect"] else tmp_path / "o")]
    assert "unknown executor 'spark'" in one_error_line([*command, *out, "--executor", "spark"])
    pytest.importorskip("ray")
    line = one_error_line([*command, *out, "--executor", "ray", "--ray-address", "127.0.0.1:1"])
    assert "cannot reach a Ray cluster" in line
    assert list(tmp_path.iterdir()) == []


def test_dry_run_prints_the_cells_and_the_episode_count(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["benchmark", str(TINY), "--out", str(tmp_path / "b"), "--dry-run"]
    )
    assert result.exit_code == 0, result.output
    assert "2 cells, 8 episodes; 2 cells with 8 episodes to run" in result.output
    assert "lqr" in result.output and "nominal" in result.output
    assert not (tmp_path / "b").exists()
