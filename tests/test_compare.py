"""``compare``: tables, marks and figures from small real evaluation outputs."""

from __future__ import annotations

import csv
import dataclasses
import errno
import json
import os
import re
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
    """Rows (controller -> cells) of the Markdown table ``title`` under ``## section``
    (after its italic note line, if any)."""
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    paragraphs = body.split(f"### {title}", 1)[1].split("\n\n")[1:]
    block = next(p for p in paragraphs if p.startswith("|"))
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
        "chirp_direct_residual_per_joint.png",  # the oracle predicts a residual
        "chirp_direct_error_boxplots.png",
        "pick-place_direct_ee_path.png",
        "pick-place_direct_error_boxplots.png",
    } <= pngs
    # No controller here has a latent context, so no context figure.
    assert not [p for p in pngs if "context_z" in p]
    for p in pngs:
        assert (report / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (report / "report.md").read_text()
    for p in pngs:
        assert f"]({p})" in text
    # The page holds the same figures inside it, one section per scenario.
    page = (report / "report.html").read_text()
    assert page.count("<figure><img") == len(pngs)
    assert page.count('<section class="scenario"') == 2
    assert "](report.html)" in text


def value(cell: str) -> float:
    """The mean of a cell ``**0.0155 (0.0142–0.0169)**`` (bold and interval stripped)."""
    return float(cell.strip("*").split(" ", 1)[0])


def test_tables_are_means_on_the_common_subset_with_intervals(
    report: Path, eval_dirs: list[Path]
) -> None:
    res = results(eval_dirs)
    text = (report / "report.md").read_text()
    tables = {t.title: t for t in build_tables(load_results(eval_dirs))["chirp (direct)"]}
    for title, key in [
        ("position tracking RMSE", "position_rmse"),
        ("velocity tracking RMSE", "velocity_rmse"),
        ("residual-torque RMSE", "residual_rmse"),
    ]:
        t = tables[title]
        rows = markdown_table(text, "chirp (direct)", f"{title} [{t.unit}]")
        assert set(CONTROLLERS) <= set(rows)
        best = t.best()
        for c in CONTROLLERS:
            # Nothing diverged here, so the common subset is every episode.
            np.testing.assert_allclose(t.rows[c], res[c]["aggregate"][key], rtol=1e-12)
            assert np.all(np.asarray(t.low[c]) <= t.rows[c])
            assert np.all(np.asarray(t.rows[c]) <= t.high[c])
            for j in range(7):
                assert value(rows[c][j]) == pytest.approx(t.rows[c][j], rel=1e-3)
                assert rows[c][j].startswith("**") == (best[j] == c), (title, j, rows[c][j])
        # Paper rows are never marked.
        paper_cells = [x for k, v in rows.items() if k.startswith("paper") for x in v]
        assert len(paper_cells) == 21 and not any(x.startswith("**") for x in paper_cells)
    assert "common subset: 2 of 2 episodes" in text
    # The CSV: the same means, marks, and the interval rows.
    with (report / "chirp_direct.csv").open() as f:
        lines = list(csv.reader(f))
    i = lines.index(["position tracking RMSE", "rad"])
    block = {r[0]: r[1:] for r in lines[i + 2 : i + 2 + 3 * len(CONTROLLERS)]}
    t = tables["position tracking RMSE"]
    for c in CONTROLLERS:
        got = [float(x.rstrip("*")) for x in block[c]]
        np.testing.assert_allclose(got, t.rows[c], rtol=1e-5)
        np.testing.assert_allclose([float(x) for x in block[f"{c} low"]], t.low[c], rtol=1e-5)
        np.testing.assert_allclose([float(x) for x in block[f"{c} high"]], t.high[c], rtol=1e-5)


def test_best_is_marked_only_where_intervals_separate() -> None:
    t = Table(
        "x",
        ["separate", "overlap", "alone"],
        {"a": [1.0, 1.0, 1.0], "b": [2.0, 1.2, float("nan")]},
        low={"a": [0.9, 0.8, 0.9], "b": [1.5, 1.0, float("nan")]},
        high={"a": [1.1, 1.1, 1.1], "b": [2.5, 1.4, float("nan")]},
    )
    assert t.best() == ["a", None, None]


def test_a_diverged_episode_leaves_the_common_subset(eval_dirs: list[Path]) -> None:
    loaded = load_results(eval_dirs[:3])
    by = {r.controller: r for r in loaded}
    nominal = by["nominal"]
    first = nominal.episodes[0]
    by["nominal"] = dataclasses.replace(
        nominal,
        episodes=(dataclasses.replace(first, diverged=True), *nominal.episodes[1:]),
    )
    tables = {t.title: t for t in build_tables(list(by.values()))["chirp (direct)"]}
    kept = [e for e in by["oracle"].episodes if e.name != first.name]
    np.testing.assert_allclose(
        tables["position tracking RMSE"].rows["oracle"],
        np.mean([e.position_rmse for e in kept], axis=0),
    )
    assert "common subset: 1 of 2 episodes" in tables["position tracking RMSE"].note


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
        mm, red = (value(v) for v in rows[c])
        assert mm == pytest.approx(1e3 * e, rel=1e-3)
        assert red == pytest.approx(100.0 * (1.0 - e / e_nom), rel=1e-3, abs=1e-3)
    assert value(rows["nominal"][1]) == 0.0
    # The oracle knows the payload: it must reduce the EE error a lot here.
    assert value(rows["oracle"][1]) > 50.0
    # Only the EE column can be marked, not the reduction.
    assert not any(r[1].startswith("**") for r in rows.values())
    div = markdown_table(
        (report / "report.md").read_text(), "chirp (direct)", "episodes and divergence"
    )
    for c in CONTROLLERS:
        assert value(div[c][0]) == res[c]["aggregate"]["episodes"]
        assert value(div[c][1]) == res[c]["aggregate"]["diverged"]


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
    assert f"page: {tmp_path / 'report.html'}" in r.output
    assert not list(tmp_path.glob("*.png"))
    assert "<table" in (tmp_path / "report.html").read_text()


def test_cli_compare_without_results_exits_2(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    r = runner.invoke(app, ["compare", str(empty), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2
    assert f"{empty}: no eval_results.json" in r.output
    assert "Traceback" not in r.output


# --------------------------------------------------------------------------- malformed inputs

JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


def valid_result(controller: str = "nominal", scenario: str = "chirp") -> dict[str, Any]:
    """A small, complete results document of the documented format (docs/eval_results.md)."""

    def per_joint() -> list[float]:  # a fresh list each time: tests edit them one by one
        return [0.01 * (j + 1) for j in range(7)]

    timing = {"p50": 1.0, "p99": 2.0, "max": 3.0, "mean": 1.1, "deadline_misses": 0}
    episode = {
        "name": "e001_t000",
        "env_id": 1,
        "traj_id": 0,
        "payload_mass": 1.5,
        "samples": 30,
        "diverged": False,
        "position_rmse": per_joint(),
        "velocity_rmse": per_joint(),
        "residual_rmse": per_joint(),
        "residual_rms_actual": per_joint(),
        "ee_rmse": 0.02,
        "fallbacks": 0,
    }
    return {
        "format": "cadelac-eval-results",
        "version": 1,
        "cadelac_version": "0.1.0",
        "controller": controller,
        "scenario": scenario,
        "mode": "direct",
        "robot": "panda",
        "run_dir": None,
        "config": {},
        "joint_names": JOINTS,
        "aggregate": {
            "episodes": 1,
            "diverged": 0,
            "fallbacks": 0,
            "position_rmse": per_joint(),
            "velocity_rmse": per_joint(),
            "residual_rmse": per_joint(),
            "residual_rms_actual": per_joint(),
            "ee_rmse": 0.02,
        },
        "timing_ms": {"total": timing, "model": dict(timing), "deadline_ms": 20.0},
        "solver_status": {"ok": 30},
        "wall_seconds": 0.5,
        "episodes": [episode],
    }


def _set(doc: dict[str, Any], key: str, value: Any) -> None:
    *parents, last = key.split(".")
    for p in parents:
        doc = doc[int(p)] if isinstance(doc, list) else doc[p]
    if value is DELETE:
        del doc[last]
    elif isinstance(doc, list):
        doc[int(last)] = value
    else:
        doc[last] = value


DELETE = object()
VALID_TEXT = json.dumps(valid_result(), indent=2)

# (file text, or a key to change and its new value) -> the message after "<file>: "
BAD_RESULTS: list[tuple[str, Any, str]] = [
    ("text", "[1, 2]", "must hold a JSON object (the eval results), got a list of 2"),
    ("text", '"results"', 'must hold a JSON object (the eval results), got "results"'),
    ("text", "", "not valid JSON (Expecting value: line 1 column 1 (char 0))"),
    ("text", VALID_TEXT[: len(VALID_TEXT) // 2], "not valid JSON (Expecting"),
    ("text", "{format: cadelac}", "not valid JSON (Expecting property name"),
    ("bytes", b"\xff\xfe{}", "not valid JSON (not UTF-8 text: invalid start byte)"),
    ("format", "other", "not a cadelac eval results file"),
    ("version", 2, "results version 2 is newer than supported 1; upgrade cadelac"),
    ("version", "1", "'version' must be an integer >= 1, got \"1\""),
    ("aggregate", DELETE, "missing key 'aggregate'"),
    ("aggregate", [], "'aggregate' must be an object, got a list of 0"),
    ("aggregate.ee_rmse", DELETE, "missing key 'aggregate.ee_rmse'"),
    ("aggregate.ee_rmse", float("nan"), "'aggregate.ee_rmse' is NaN (must be a finite number)"),
    ("aggregate.ee_rmse", float("inf"), "'aggregate.ee_rmse' is Infinity (must be a finite"),
    ("aggregate.ee_rmse", "0.02", "'aggregate.ee_rmse' must be a number, got \"0.02\""),
    ("aggregate.episodes", True, "'aggregate.episodes' must be an integer >= 1, got true"),
    ("aggregate.episodes", 0, "'aggregate.episodes' must be an integer >= 1, got 0"),
    ("aggregate.diverged", 2, "'aggregate.diverged' must be <= aggregate.episodes = 1, got 2"),
    ("aggregate.position_rmse", [0.1] * 6, "'aggregate.position_rmse' must be a list of 7"),
    ("aggregate.velocity_rmse.3", None, "'aggregate.velocity_rmse[3]' must be a number, got null"),
    ("aggregate.residual_rmse.0", float("-inf"), "'aggregate.residual_rmse[0]' is -Infinity"),
    ("timing_ms.total.p50", -1.0, "'timing_ms.total.p50' must be a number >= 0, got -1.0"),
    ("timing_ms.model.deadline_misses", DELETE, "missing key 'timing_ms.model.deadline_misses'"),
    ("timing_ms.deadline_ms", 0.0, "'timing_ms.deadline_ms' must be a period > 0 ms, got 0.0"),
    ("solver_status.ok", 1.5, "'solver_status.ok' must be an integer >= 0, got 1.5"),
    ("joint_names", "q1 q2", "'joint_names' must be a non-empty list"),
    ("scenario", "../../etc/x", "'scenario' must be a name of letters"),
    ("controller", "", "'controller' must be a non-empty string, got \"\""),
    ("run_dir", 5, "'run_dir' must be a non-empty string, got 5"),
    ("wall_seconds", float("nan"), "'wall_seconds' is NaN (must be a finite number)"),
    ("episodes", [], "'episodes' must be a list of aggregate.episodes = 1"),
    ("episodes.0.diverged", 0, "'episodes[0].diverged' must be true or false, got 0"),
    ("episodes.0.ee_rmse", float("nan"), "'episodes[0].ee_rmse' is NaN"),
    ("episodes.0.position_rmse.6", "x", "'episodes[0].position_rmse[6]' must be a number"),
]  # fmt: skip


def write_result(path: Path, key: str, value: Any) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    f = path / "eval_results.json"
    if key == "text":
        f.write_text(value)
    elif key == "bytes":
        f.write_bytes(value)
    else:
        doc = valid_result()
        _set(doc, key, value)
        f.write_text(json.dumps(doc))  # NaN and Infinity as Python's json writes them
    return f


def test_the_valid_document_is_accepted(tmp_path: Path) -> None:
    d = tmp_path / "ev"
    write_result(d, "text", VALID_TEXT)
    r = runner.invoke(app, ["compare", str(d), "--out", str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "rep" / "report.md").is_file()


@pytest.mark.parametrize(("key", "value", "message"), BAD_RESULTS)
def test_malformed_results_give_one_line_and_write_nothing(
    tmp_path: Path, key: str, value: Any, message: str
) -> None:
    good = tmp_path / "good"
    write_result(good, "text", json.dumps(valid_result("lqr")))
    f = write_result(tmp_path / "bad", key, value)
    out = tmp_path / "rep"
    r = runner.invoke(app, ["compare", str(good), str(f.parent), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    (line,) = [x for x in r.output.splitlines() if x.strip()]
    assert line.startswith(f"error: {f}: {message}"), line
    assert not out.exists()
    with pytest.raises(CadelacError, match="^" + re.escape(f"{f}: {message}")):
        load_results([good, f.parent])


def test_results_that_cannot_share_a_table_are_refused(tmp_path: Path) -> None:
    a = write_result(tmp_path / "a", "text", json.dumps(valid_result("lqr")))
    b = write_result(tmp_path / "b", "text", json.dumps(valid_result("lqr")))
    with pytest.raises(CadelacError, match=f"^{re.escape(str(b))}: controller 'lqr' on chirp"):
        load_results([a.parent, b.parent])
    other = valid_result("nominal")
    other["joint_names"] = JOINTS[:6]
    for part in ("position_rmse", "velocity_rmse", "residual_rmse", "residual_rms_actual"):
        other["aggregate"][part] = other["aggregate"][part][:6]
        other["episodes"][0][part] = other["episodes"][0][part][:6]
    c = write_result(tmp_path / "c", "text", json.dumps(other))
    with pytest.raises(CadelacError, match=f"^{re.escape(str(c))}: joint_names differ"):
        load_results([a.parent, c.parent])


def test_a_log_without_the_figure_arrays_is_refused_before_writing(tmp_path: Path) -> None:
    from cadelac.io import DatasetAttrs, EpisodeRecord, write_log

    d = tmp_path / "ev"
    write_result(d, "text", VALID_TEXT)
    z = np.zeros((4, 7))
    ep = EpisodeRecord(
        env_id=1, traj_id=0, payload_mass=1.0, payload_com=np.zeros(3), seed=0, q0=np.zeros(7),
        t=0.02 * np.arange(4), q=z, qd=z, qdd=z, qdd_true=z, tau=z, tau_nom=z, tau_res=z,
        q_ref=z, qd_ref=z, qdd_ref=z,
    )  # fmt: skip
    attrs = DatasetAttrs(
        robot="panda", dt=0.02, joint_names=JOINTS, config={}, seed=0, kind="eval-log"
    )
    write_log(d / "episodes.h5", attrs, [ep])
    out = tmp_path / "rep"
    r = runner.invoke(app, ["compare", str(d), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert f"{d / 'episodes.h5'}: lacks array(s) tau_pred, ee_pos, ee_ref" in r.output
    assert not out.exists()
    assert runner.invoke(app, ["compare", str(d), "--out", str(out), "--no-figures"]).exit_code == 0


def test_full_disk_while_writing_the_report_keeps_the_old_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import cadelac.compare as compare_mod

    d = tmp_path / "ev"
    write_result(d, "text", VALID_TEXT)
    out = tmp_path / "rep"
    out.mkdir()
    (out / "report.md").write_text("old report\n")
    real = compare_mod.write_markdown

    def full(tables: Any, path: Path, figures: list[str], *rest: Any) -> None:
        real(tables, path, figures, *rest)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(compare_mod, "write_markdown", full)
    r = runner.invoke(app, ["compare", str(d), "--out", str(out), "--no-figures"])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    (line,) = [x for x in r.output.splitlines() if x.strip()]
    assert re.fullmatch(
        rf"error: {re.escape(str(out))}/\.compare-\w+/report\.md: cannot write the report: "
        r"No space left on device \(errno 28\)",
        line,
    ), line
    # The CSV rendered before the failure was not moved in; the old report is untouched.
    assert sorted(p.name for p in out.iterdir()) == ["report.md"]
    assert (out / "report.md").read_text() == "old report\n"
