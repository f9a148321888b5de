"""Which videos a comparison gets: those eval left, the side-by-side ones, bad choices."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cadelac_cli.main import app

runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "1000")


def test_compare_embeds_the_videos_of_the_eval_dirs(
    pick_place_evals: dict[str, Path], tmp_path: Path
) -> None:
    d = tmp_path / "lqr"
    shutil.copytree(pick_place_evals["lqr"], d)
    args = ["--seconds", "0.3", "--width", "96", "--height", "64", "--fps", "10"]
    assert runner.invoke(app, ["render", str(d), *args]).exit_code == 0
    out = tmp_path / "rep"
    r = runner.invoke(app, ["compare", str(d), str(pick_place_evals["nominal"]), "--out", str(out)])
    assert r.exit_code == 0, r.output
    page = (out / "report.html").read_text()
    assert page.count("<video") == 1 and "lqr, episode e001_t000" in page
    # Without them, none.
    r = runner.invoke(app, ["compare", str(d), "--out", str(tmp_path / "bare"), "--no-videos"])
    assert r.exit_code == 0 and "<video" not in (tmp_path / "bare" / "report.html").read_text()


@pytest.mark.parametrize(
    ("pair", "message"),
    [
        (
            "nominal,oracle",
            "--side-by-side: no results of controller 'oracle'; compared: lqr, nominal",
        ),
        ("nominal", "--side-by-side needs two or more different controllers"),
        ("nominal,nominal", "--side-by-side needs two or more different controllers"),
    ],
)
def test_bad_side_by_side_is_one_line_and_nothing_written(
    pick_place_evals: dict[str, Path], tmp_path: Path, pair: str, message: str
) -> None:
    out = tmp_path / "rep"
    dirs = [str(pick_place_evals["nominal"]), str(pick_place_evals["lqr"])]
    r = runner.invoke(app, ["compare", *dirs, "--out", str(out), "--side-by-side", pair])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.output
    assert not out.exists()
