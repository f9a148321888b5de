"""``cadelac eval`` through typer's CliRunner: tables on success, exit 2 on user errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cadelac_cli.main import app

runner = CliRunner()
TINY = ["--envs", "1", "--trajs", "1", "--duration", "0.4"]


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    # Rich wraps at the terminal width (80 under CliRunner); keep messages on one line.
    monkeypatch.setenv("COLUMNS", "1000")


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["eval", *args])


def fake_run(tmp_path: Path, dataset_seed: int) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(f"dataset_seed: {dataset_seed}\nmodel: {{nz: 8}}\n")
    return run


def test_success_prints_the_tables(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    r = invoke("--controller", "lqr", *TINY, "--seed", "4", "--out", str(out))
    assert r.exit_code == 0, r.output
    for text in (
        "lqr on chirp (direct), 1 episodes, 0 diverged",
        "position RMSE [rad]",
        "velocity RMSE [rad/s]",
        "residual-torque RMSE [N·m]",
        "controller time [ms]",
        f"results in {out}",
    ):
        assert text in r.output
    res = json.loads((out / "eval_results.json").read_text())
    assert res["config"]["scenario_config"]["seed"] == 4
    assert res["config"]["scenario_config"]["duration"] == 0.4
    # A second run into the same directory is refused, --force overwrites.
    again = invoke("--controller", "lqr", *TINY, "--seed", "4", "--out", str(out))
    assert again.exit_code == 2 and "--force" in again.output
    forced = invoke("--controller", "lqr", *TINY, "--seed", "4", "--out", str(out), "--force")
    assert forced.exit_code == 0, forced.output


def test_mpc_settings_reach_the_controller(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    r = invoke("--controller", "nominal", *TINY, "--mpc", "qp_mode=robust", "--out", str(out))
    assert r.exit_code == 0, r.output
    res = json.loads((out / "eval_results.json").read_text())
    assert res["config"]["options"] == {"mpc": {"qp_mode": "robust"}}


def test_robot_mode(tmp_path: Path) -> None:
    r = invoke("--controller", "lqr", *TINY, "--mode", "robot", "--out", str(tmp_path / "r"))
    assert r.exit_code == 0, r.output
    assert "lqr on chirp (robot)" in r.output


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--controller", "pid"], "unknown controller 'pid'; available: cadelac, ekf, ekf-paper"),
        (["--controller", "rls", "-o", "rls.forgetting=2"], "forgetting must be > 0 and <= 1"),
        (["--controller", "ekf", "-o", "ekf.q_force=-1"], "q_force"),
        (["--controller", "nominal", "-o", "mpc.horizon=3"], "give MPC settings with --mpc"),
        (["--controller", "lqr", "--scenario", "spiral"], "unknown scenario 'spiral'"),
        (["--controller", "lqr", "--mode", "hybrid"], "mode must be 'direct' or 'robot'"),
        (["--controller", "lqr", "--envs", "0"], "envs must be >= 1"),
        (["--controller", "lqr", "--trajs", "100000"], "trajs must be >= 1 and <= 10000"),
        (["--controller", "lqr", "--duration", "-1"], "duration must be > 0"),
        (["--controller", "lqr", "--duration", "nan"], "duration must be a finite number, got NaN"),
        (["--controller", "lqr", "--duration", "inf"], "duration must be a finite number, got inf"),
        (["--controller", "lqr", "--seed", "-1"], "seed must be >= 0, got -1"),
        (["--controller", "lqr", "--workers", "0"], "--workers must be >= 1"),
        (["--controller", "lqr", "--out", "/proc/cadelac-test"], "cannot create it in /proc"),
        (
            ["--controller", "nominal", "--mpc", "residual_inertia_scale=abc"],
            "mpc.residual_inertia_scale must be a finite number, got the text 'abc'",
        ),
        (
            ["--controller", "nominal", "--mpc", "residual_inertia_scale=.nan"],
            "mpc.residual_inertia_scale must be a finite number, got NaN",
        ),
        (
            ["--controller", "nominal", "--mpc", "fallback_kp=[1, 2]"],
            "mpc: fallback_kp has 2 entries, expected 7",
        ),
        (
            ["--controller", "nominal", "--mpc", "qp_max_iter=1.5"],
            "mpc.qp_max_iter must be an integer, got 1.5",
        ),
        (["--controller", "cadelac"], "the cadelac controller needs --run DIR"),
        (
            ["--controller", "nominal", "--mpc", "horizon_len=3"],
            "unknown MPC setting 'horizon_len'",
        ),
        (["--controller", "nominal", "--mpc", "qp_mode"], "--mpc expects KEY=VALUE"),
        (
            ["--controller", "nominal", "--mpc", "residual_projection=maybe"],
            "mpc.residual_projection must be one of 'none', 'flange', got 'maybe'",
        ),
    ],
)
def test_user_errors_exit_2_with_a_message(flags: list[str], message: str, tmp_path: Path) -> None:
    out = tmp_path / "ev"
    if "--out" not in flags:
        flags = [*flags, "--out", str(out)]
    r = invoke(*TINY, *flags)  # the last of a repeated option wins
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert "Traceback" not in r.output
    assert not out.exists()


def test_eval_seed_equal_to_dataset_seed_is_refused(tmp_path: Path) -> None:
    run = fake_run(tmp_path, dataset_seed=5)
    out = tmp_path / "ev"
    r = invoke("--controller", "lqr", "--run", str(run), "--seed", "5", *TINY, "--out", str(out))
    assert r.exit_code == 2
    assert "evaluation seed 5 equals the training dataset's seed" in r.output
    assert not out.exists()
    # Another seed passes the check (lqr itself ignores the run).
    ok = invoke("--controller", "lqr", "--run", str(run), "--seed", "6", *TINY, "--out", str(out))
    assert ok.exit_code == 0, ok.output


def test_cadelac_with_a_missing_run_is_a_clear_error(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    r = invoke("--controller", "cadelac", "--run", str(tmp_path / "nope"), *TINY, "--out", str(out))
    assert r.exit_code == 2, r.output
    assert f"no run directory or checkpoint at {tmp_path / 'nope'}" in r.output
    assert "Traceback" not in r.output
    assert not out.exists()


def test_shipped_paper_literal_config_sets_the_mpc(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    r = invoke("--controller", "nominal", *TINY, "--config", "paper-literal", "--out", str(out))
    assert r.exit_code == 0, r.output
    res = json.loads((out / "eval_results.json").read_text())
    assert res["config"]["options"] == {
        "mpc": {"residual_projection": "none", "torque_cost": "absolute"}
    }


def test_eval_config_file_keys_are_checked(tmp_path: Path) -> None:
    cfg = tmp_path / "e.yaml"
    cfg.write_text("mpc: {horizon_len: 3}\n")
    r = invoke("--controller", "nominal", *TINY, "--config", str(cfg), "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and "unknown MPC setting 'horizon_len'" in r.output
    cfg.write_text("scenario: chirp\n")
    r = invoke("--controller", "nominal", *TINY, "--config", str(cfg), "--out", str(tmp_path / "o"))
    # Keys other than mpc are the policy's options, checked against what it declares.
    assert r.exit_code == 2 and "unknown --option 'scenario' for nominal; valid: mpc" in r.output


def test_a_run_is_evaluated_on_the_arm_it_was_trained_for(tmp_path: Path) -> None:
    """Without --robot, eval simulates the run's arm; --robot naming another arm is refused
    in one line before anything runs (a Panda model on the FR3 would mix two arms)."""
    pytest.importorskip("franky_sim", reason="the FR3 URDF ships with franky-sim")
    from cadelac.io.rundir import RunDir

    run = tmp_path / "fr3_run"
    RunDir.create(run, {"epochs": 1}, seed=0, extra={"robot": "fr3"})
    base = ["eval", "--controller", "cadelac", "--run", str(run), "--envs", "1", "--trajs", "1"]
    r = runner.invoke(app, [*base, "--robot", "panda", "--out", str(tmp_path / "a")])
    assert r.exit_code == 2, r.output
    assert "trained for the 'fr3' arm" in r.output and "--robot fr3" in r.output
    assert not (tmp_path / "a").exists()
    # Its own arm passes the check (and stops later: this run has no checkpoint).
    r = runner.invoke(app, [*base, "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "trained for the" not in r.output, r.output
