"""``cadelac demo`` end to end on tiny sizes: collect → train (smoke preset) → eval → compare."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest
from typer.testing import CliRunner

import cadelac.demo as demo
from cadelac.demo import DemoReport, run_demo
from cadelac.io import RunDir, open_dataset
from cadelac.scenarios import ScenarioConfig, default_mode
from cadelac_cli.main import app


@pytest.fixture
def tiny(monkeypatch: pytest.MonkeyPatch) -> None:
    # Short evaluation episodes.
    monkeypatch.setattr(demo, "ScenarioConfig", functools.partial(ScenarioConfig, duration=0.4))


@pytest.mark.usefixtures("tiny")
def test_run_demo_produces_a_report(tmp_path: Path) -> None:
    lines: list[str] = []
    rep = run_demo(
        tmp_path,
        envs=5,
        trajs=1,
        workers=1,
        eval_envs=1,
        eval_trajs=1,
        preset="smoke",
        log=lines.append,
    )
    assert rep.report == tmp_path / "report" / "report.md" and rep.report.is_file()
    with open_dataset(rep.dataset) as ds:
        assert ds.attrs.kind == "dataset"
        # unloaded env 0 + 5 payload envs (one for validation), 1 trajectory each
        assert len(ds.episode_names) == 6
    assert rep.run_dir == tmp_path / "run"
    assert RunDir.open(rep.run_dir).checkpoint_path("best").is_file()  # trained for real
    controllers = list(demo.DEMO_CONTROLLERS)
    assert "cadelac" in controllers
    assert len(rep.eval_dirs) == len(controllers) * len(demo.DEMO_SCENARIOS)
    for d in rep.eval_dirs:
        assert (d / "eval_results.json").is_file()
    text = rep.report.read_text()
    for scn in demo.DEMO_SCENARIOS:
        assert f"## {scn} ({default_mode(scn)})" in text  # the paper's mode per scenario
    for c in controllers:
        assert f"| {c} |" in text
    assert lines[0].startswith("[1/4] collect") and lines[-1] == "[4/4] compare"
    # The page the demo points to holds the tables, the figures and the one video.
    assert rep.page == tmp_path / "report" / "report.html"
    page = rep.page.read_text()
    assert page.count("<video") == 1 and 'src="data:video/mp4;base64,' in page
    assert (tmp_path / "report" / "pick-place_robot_nominal_vs_cadelac.mp4").is_file()
    assert page.count('<table class="results">') >= len(demo.DEMO_SCENARIOS) * 5
    # The cadelac policy logs its context, and compare draws it for every scenario.
    for scn in demo.DEMO_SCENARIOS:
        with open_dataset(tmp_path / "eval" / f"cadelac_{scn}" / "episodes.h5") as ds:
            ep = ds.episode(ds.episode_names[0])
            assert ep.extra_arrays["z"].shape == (ep.num_samples, 10)  # the default nz
        with open_dataset(tmp_path / "eval" / f"nominal_{scn}" / "episodes.h5") as ds:
            assert "z" not in ds.array_names
        assert (tmp_path / "report" / f"{scn}_{default_mode(scn)}_context_z_cadelac.png").is_file()
    assert f"[2/4] train the smoke preset → {rep.run_dir}" in lines

    # A second run reuses the dataset and resumes the finished run (one evaluation only, to
    # stay quick).
    again: list[str] = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(demo, "DEMO_SCENARIOS", ("pick-place",))
        mp.setattr(demo, "DEMO_CONTROLLERS", ("nominal",))
        run_demo(
            tmp_path, envs=5, trajs=1, workers=1, eval_envs=1, preset="smoke", log=again.append
        )
    assert again[0] == f"[1/4] reusing {rep.dataset}"


def test_cli_demo_prints_the_report(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import cadelac_cli.demo as cli_demo

    seen: dict[str, object] = {}

    def fake(out: Path, **kw: object) -> DemoReport:
        seen.update(kw, out=out)
        return DemoReport(
            out=out,
            dataset=out / "d.h5",
            run_dir=out / "run",
            report=out / "report" / "report.md",
            page=out / "report" / "report.html",
        )

    monkeypatch.setenv("COLUMNS", "1000")
    monkeypatch.setattr(cli_demo, "run_demo", fake)
    r = CliRunner().invoke(app, ["demo", "--out", str(tmp_path), "--workers", "2"])
    assert r.exit_code == 0, r.output
    assert f"report: {tmp_path / 'report' / 'report.md'}" in r.output
    assert f"open in a browser: {tmp_path / 'report' / 'report.html'}" in r.output
    assert seen["out"] == tmp_path and seen["workers"] == 2 and seen["force"] is False
