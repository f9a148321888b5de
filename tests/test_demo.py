"""``cadelac demo`` end to end on tiny sizes: collect → (train) → eval → compare."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import cadelac.demo as demo
from cadelac.demo import DemoReport, run_demo
from cadelac.io import open_dataset
from cadelac.scenarios import ScenarioConfig, default_mode
from cadelac_cli.main import app


@pytest.fixture
def tiny(monkeypatch: pytest.MonkeyPatch) -> None:
    # Short episodes, and no training step even if a training module appears meanwhile.
    monkeypatch.setattr(demo, "ScenarioConfig", functools.partial(ScenarioConfig, duration=0.4))
    monkeypatch.setitem(sys.modules, "cadelac.train", None)


@pytest.mark.usefixtures("tiny")
def test_run_demo_produces_a_report(tmp_path: Path) -> None:
    lines: list[str] = []
    rep = run_demo(
        tmp_path, envs=2, trajs=1, workers=1, eval_envs=1, eval_trajs=1, log=lines.append
    )
    assert rep.report == tmp_path / "report" / "report.md" and rep.report.is_file()
    with open_dataset(rep.dataset) as ds:
        assert ds.attrs.kind == "dataset"
        assert len(ds.episode_names) == 3  # unloaded env 0 + 2 payload envs, 1 trajectory each
    assert rep.run_dir is None
    assert any(s.startswith("train") for s in rep.skipped)
    assert "eval cadelac (not available)" in rep.skipped
    controllers = [c for c in demo.DEMO_CONTROLLERS if c != "cadelac"]
    assert len(rep.eval_dirs) == len(controllers) * len(demo.DEMO_SCENARIOS)
    for d in rep.eval_dirs:
        assert (d / "eval_results.json").is_file()
    text = rep.report.read_text()
    for scn in demo.DEMO_SCENARIOS:
        assert f"## {scn} ({default_mode(scn)})" in text  # the paper's mode per scenario
    for c in controllers:
        assert f"| {c} |" in text
    assert lines[0].startswith("[1/4] collect") and lines[-1] == "[4/4] compare"

    # A second run reuses the dataset (one scenario only, to stay quick).
    again: list[str] = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(demo, "DEMO_SCENARIOS", ("pick-place",))
        run_demo(tmp_path, envs=2, trajs=1, workers=1, eval_envs=1, log=again.append)
    assert again[0] == f"[1/4] reusing {rep.dataset}"


def test_cli_demo_prints_skips_and_report(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import cadelac_cli.demo as cli_demo

    seen: dict[str, object] = {}

    def fake(out: Path, **kw: object) -> DemoReport:
        seen.update(kw, out=out)
        return DemoReport(
            out=out,
            dataset=out / "d.h5",
            run_dir=None,
            skipped=["train (x)"],
            report=out / "report" / "report.md",
        )

    monkeypatch.setenv("COLUMNS", "1000")
    monkeypatch.setattr(cli_demo, "run_demo", fake)
    r = CliRunner().invoke(app, ["demo", "--out", str(tmp_path), "--workers", "2"])
    assert r.exit_code == 0, r.output
    assert "skipped: train (x)" in r.output
    assert f"report: {tmp_path / 'report' / 'report.md'}" in r.output
    assert seen["out"] == tmp_path and seen["workers"] == 2 and seen["force"] is False
