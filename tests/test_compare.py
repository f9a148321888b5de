"""``compare``: tables, marks and figures from small real evaluation outputs."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cadelac.compare import Table, build_tables, compare, load_results, paper_tables
from cadelac.errors import CadelacError
from cadelac.evaluate import EvalConfig, ScenarioConfig, evaluate
from cadelac_cli.main import app

CONTROLLERS = ("lqr", "nominal", "oracle")
runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "1000")


@pytest.fixture(scope="module")
def eval_dirs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("evals")
    small = ScenarioConfig(envs=2, trajs=1, seed=2, duration=0.6, mass_range=(1.0, 3.0))
    dirs = []
    for c in CONTROLLERS:
        dirs.append(root / c)
        evaluate(EvalConfig(controller=c, scenario_config=small), dirs[-1])
    # A second scenario: its own section, without paper rows.
    dirs.append(root / "lqr_pp")
    pp = ScenarioConfig(duration=0.4)
    evaluate(EvalConfig(controller="lqr", scenario="pick-place", scenario_config=pp), dirs[-1])
    return dirs


@pytest.fixture(scope="module")
def report(eval_dirs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    _, path = compare(eval_dirs, out)
    assert path == out / "report.md"
    return out


def results(eval_dirs: list[Path]) -> dict[str, dict[str, Any]]:
    return {d.name: json.loads((d / "eval_results.json").read_text()) for d in eval_dirs}


def markdown_table(text: str, section: str, title: str) -> dict[str, list[str]]:
    """Rows (controller -> cells) of the Markdown table ``title`` under ``## section``."""
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    block = body.split(f"### {title}", 1)[1].split("\n\n", 2)[1]
    rows = {}
    for line in block.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def test_report_csv_and_figures_exist(report: Path) -> None:
    names = {p.name for p in report.iterdir()}
    assert {"report.md", "chirp_direct.csv", "pick-place_direct.csv"} <= names
    pngs = {n for n in names if n.endswith(".png")}
    assert {
        "chirp_direct_ee_path.png",
        "chirp_direct_joint4_over_time.png",
        "chirp_direct_rmse_bars.png",
        "pick-place_direct_rmse_bars.png",
    } <= pngs
    for p in pngs:
        assert (report / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (report / "report.md").read_text()
    for p in pngs:
        assert f"]({p})" in text


def test_best_per_column_is_marked(report: Path, eval_dirs: list[Path]) -> None:
    res = results(eval_dirs)
    text = (report / "report.md").read_text()
    for title, key in [
        ("position tracking RMSE [rad]", "position_rmse"),
        ("velocity tracking RMSE [rad/s]", "velocity_rmse"),
        ("residual-torque RMSE [N·m]", "residual_rmse"),
    ]:
        rows = markdown_table(text, "chirp (direct)", title)
        assert set(CONTROLLERS) <= set(rows)
        for j in range(7):
            values = {c: res[c]["aggregate"][key][j] for c in CONTROLLERS}
            best = min(values, key=lambda c: values[c])
            for c in CONTROLLERS:
                assert rows[c][j].startswith("**") == (c == best), (title, j, rows[c][j])
            # Paper rows are never marked.
            paper_cells = [x for k, v in rows.items() if k.startswith("paper") for x in v]
            assert len(paper_cells) == 21 and not any(x.startswith("**") for x in paper_cells)
    # The same marks in the CSV ("*" suffix).
    with (report / "chirp_direct.csv").open() as f:
        lines = list(csv.reader(f))
    i = lines.index(["position tracking RMSE", "rad"])
    csv_rows = {r[0]: r[1:] for r in lines[i + 2 : i + 2 + len(CONTROLLERS)]}
    for j in range(7):
        values = {c: res[c]["aggregate"]["position_rmse"][j] for c in CONTROLLERS}
        best = min(values, key=lambda c: values[c])
        assert [c for c in CONTROLLERS if csv_rows[c][j].endswith("*")] == [best]
        for c in CONTROLLERS:
            assert float(csv_rows[c][j].rstrip("*")) == pytest.approx(values[c], rel=1e-5)


def test_ee_reduction_against_nominal(report: Path, eval_dirs: list[Path]) -> None:
    res = results(eval_dirs)
    e_nom = res["nominal"]["aggregate"]["ee_rmse"]
    rows = markdown_table(
        (report / "report.md").read_text(),
        "chirp (direct)",
        "end-effector RMSE and reduction vs nominal MPC",
    )
    for c in CONTROLLERS:
        e = res[c]["aggregate"]["ee_rmse"]
        mm, red, n_div = (float(v.strip("*")) for v in rows[c])
        assert n_div == res[c]["aggregate"]["diverged"]
        assert mm == pytest.approx(1e3 * e, rel=1e-3)
        assert red == pytest.approx(100.0 * (1.0 - e / e_nom), rel=1e-3, abs=1e-3)
    assert float(rows["nominal"][1]) == 0.0
    # The oracle knows the payload: it must reduce the EE error a lot here.
    assert float(rows["oracle"][1]) > 50.0
    # Only the EE column is marked, not the reduction.
    assert not any(r[1].startswith("**") for r in rows.values())
    best = min(CONTROLLERS, key=lambda c: res[c]["aggregate"]["ee_rmse"])
    assert rows[best][0].startswith("**")


def test_chirp_tables_carry_the_paper_rows(report: Path) -> None:
    text = (report / "report.md").read_text()
    paper = paper_tables()
    for title, rows in [
        ("residual-torque RMSE [N·m]", paper["sim_residual_torque_rmse"]),
        ("position tracking RMSE [rad]", paper["sim_tracking_rmse"]["position"]),
        ("velocity tracking RMSE [rad/s]", paper["sim_tracking_rmse"]["velocity"]),
    ]:
        table = markdown_table(text, "chirp (direct)", title)
        for name in ("nominal", "cadelac", "ekf"):
            cells = table[f"paper: {name}"]
            np.testing.assert_allclose([float(c) for c in cells], rows[name])
        assert "paper: note" not in table
    # Pick-place carries the paper's pick-and-place rows; timing has none.
    pp = markdown_table(text, "pick-place (direct)", "position tracking RMSE [rad]")
    np.testing.assert_allclose(
        [float(c) for c in pp["paper: cadelac"]],
        paper["real_pickplace_tracking_rmse"]["position"]["cadelac"],
    )
    assert "paper: nominal" not in markdown_table(text, "chirp (direct)", "controller time [ms]")


def test_controller_time_table(eval_dirs: list[Path]) -> None:
    res = results(eval_dirs)
    tables = build_tables(load_results(eval_dirs))
    (timing,) = [t for t in tables["chirp (direct)"] if t.title == "controller time"]
    for c in CONTROLLERS:
        total = res[c]["timing_ms"]["total"]
        assert timing.rows[c][0] == total["p50"] and timing.rows[c][2] == total["p99"]
    assert "end-effector RMSE and reduction vs nominal MPC" not in [
        t.title for t in tables["pick-place (direct)"]
    ]  # no nominal run there: no reduction to compute


def test_table_best_skips_missing_values() -> None:
    t = Table("x", ["a", "b", "c"], {"p": [1.0, float("nan"), 3.0], "q": [2.0, float("nan"), 1.0]})
    assert t.best() == ["p", None, "q"]
    assert Table("y", ["a"], {"p": [1.0], "q": [2.0]}, lower_is_better=False).best() == ["q"]


def test_load_results_errors(tmp_path: Path) -> None:
    with pytest.raises(CadelacError, match=r"no eval_results\.json"):
        load_results([tmp_path])
    (tmp_path / "eval_results.json").write_text("{not json")
    with pytest.raises(CadelacError, match="not valid JSON"):
        load_results([tmp_path])
    (tmp_path / "eval_results.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(CadelacError, match="not a cadelac eval results file"):
        load_results([tmp_path])


def test_cli_compare(eval_dirs: list[Path], tmp_path: Path) -> None:
    r = runner.invoke(
        app, ["compare", *map(str, eval_dirs[:3]), "--out", str(tmp_path), "--no-figures"]
    )
    assert r.exit_code == 0, r.output
    assert "chirp (direct): position tracking RMSE [rad]" in r.output
    assert f"report: {tmp_path / 'report.md'}" in r.output
    assert not list(tmp_path.glob("*.png"))


def test_cli_compare_without_results_exits_2(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    r = runner.invoke(app, ["compare", str(empty), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2
    assert f"{empty}: no eval_results.json" in r.output
    assert "Traceback" not in r.output
