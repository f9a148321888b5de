"""``deploy`` end to end on the sim backend: logs that ``compare`` reads, run-dir checks,
confirmation for real robots, dry run."""

import json
from pathlib import Path

import numpy as np
import pytest
from mock_robot import MockRobot

from cadelac.compare import build_tables, load_results
from cadelac.deploy import DeployAborted, DeployConfig, LoopConfig, deploy
from cadelac.deploy.robots import is_loopback, parse_robot_url
from cadelac.errors import ConfigError, RunDirError
from cadelac.io import open_dataset, validate_dataset
from cadelac.io.rundir import RunDir
from cadelac.robot import NominalModel, get_robot

FAST = LoopConfig(approach_min_time=0.2, settle_time=0.2)
FAKE = "fakes:fake"


def _cfg(**kw: object) -> DeployConfig:
    base = dict(
        robot="sim",
        controller="fake",
        factory=FAKE,
        reference="lemniscate",
        time_scale=2.5,
        duration=2.0,
        feedforward="inline",
        realtime=False,
        loop=FAST,
        # The ideal world: there the inverse-dynamics fake's nominal model is exact.
        world="ideal",
    )
    base.update(kw)
    return DeployConfig(**base)  # type: ignore[arg-type]


def test_sim_deploy_writes_logs_compare_reads(tmp_path: Path) -> None:
    out = deploy(_cfg(payload=(0.0, (0.0, 0.0, 0.0))), tmp_path / "d")
    s = out.summary
    assert s["deploy"]["completed"] and s["mode"] == "deploy-sim"
    assert s["robot"] == "panda" and s["deploy"]["payload_mass"] == 0.0
    # Tracking bound of the sim backend with the inverse-dynamics fake (no payload: the
    # nominal model is exact): the paper's small gains and a 50 Hz feed-forward hold, on the
    # lemniscate 2.5x slower.
    assert max(s["episodes"][0]["position_rmse"]) < 0.01
    # With the scenario's 0.3 kg payload the nominal feed-forward misses its gravity: the
    # residual the learned model is for.
    heavy = deploy(_cfg(), tmp_path / "h").summary
    assert heavy["deploy"]["payload_mass"] == pytest.approx(0.3)
    assert max(heavy["episodes"][0]["position_rmse"]) > 0.05
    for name in ("episodes.h5", "loop.h5"):
        attrs = validate_dataset(tmp_path / "d" / name)
        assert attrs.kind == "deploy-log" and attrs.robot == "panda"
    with open_dataset(tmp_path / "d" / "episodes.h5") as ds:
        ep = ds.episode(ds.episode_names[0])
        assert ds.attrs.dt == 0.02 and ep.num_samples == 100
        np.testing.assert_allclose(np.diff(ep.t), 0.02, atol=1e-9)
    with open_dataset(tmp_path / "d" / "loop.h5") as ds:
        ep = ds.episode(ds.episode_names[0])
        assert ds.attrs.dt == 0.001 and ep.num_samples > 2000
        assert {"tau_cmd", "tau_mpc", "ff_scale", "compute_us", "phase"} <= set(ep.extra_arrays)
    results = load_results([tmp_path / "d"])
    tables = build_tables(results)
    assert "lemniscate (deploy-sim)" in tables
    timing = json.loads((tmp_path / "d" / "deploy_summary.json").read_text())["timing"]
    assert {"period_ms", "jitter_ms", "missed_cycles", "mpc", "compute_us"} <= set(timing)
    with pytest.raises(RunDirError, match="--force"):
        deploy(_cfg(), tmp_path / "d")


def test_fr3_model_on_the_sim(tmp_path: Path) -> None:
    pytest.importorskip("franky_sim", reason="the FR3 URDF ships with franky-sim")
    out = deploy(_cfg(arm="fr3", duration=1.0), tmp_path / "fr3")
    assert out.summary["robot"] == "fr3" and out.summary["deploy"]["completed"]


def _run_dir(tmp_path: Path, config: dict) -> Path:
    p = tmp_path / "run"
    RunDir.create(p, config, seed=0)
    return p


def test_run_trained_for_another_arm_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("franky_sim", reason="the FR3 URDF ships with franky-sim")
    run = _run_dir(tmp_path, {"robot": "panda", "epochs": 1})
    with pytest.raises(RunDirError, match="trained for the 'panda' arm"):
        deploy(_cfg(run_dir=str(run), arm="fr3"), tmp_path / "o")
    unrecorded = tmp_path / "u"
    RunDir.create(unrecorded, {"epochs": 1}, seed=0)
    with pytest.raises(RunDirError, match="--trained-on"):
        deploy(_cfg(run_dir=str(unrecorded)), tmp_path / "o")
    with pytest.raises(RunDirError, match="trained for the 'fr3' arm"):
        deploy(_cfg(run_dir=str(unrecorded), trained_on="fr3", arm="panda"), tmp_path / "o")


def test_panda_trained_run_is_refused_on_the_fr3(tmp_path: Path) -> None:
    """A run as ``cadelac train`` writes it (the arm only in ``meta.json``'s
    ``extra.robot``, from the dataset) is refused on the FR3 before anything connects:
    by ``--arm fr3`` on the sim, and by the arm a pylibfranka/franky URL implies."""
    pytest.importorskip("franky_sim", reason="the FR3 URDF ships with franky-sim")
    run = tmp_path / "panda_run"
    RunDir.create(run, {"epochs": 1}, seed=0, extra={"robot": "panda", "dataset": "x.h5"})
    with pytest.raises(RunDirError, match=r"trained for the 'panda' arm; refusing .* 'fr3'"):
        deploy(_cfg(run_dir=str(run), arm="fr3"), tmp_path / "o")
    for url in ("pylibfranka://127.0.0.1", "franky://127.0.0.1"):
        with pytest.raises(RunDirError, match="trained for the 'panda' arm"):
            deploy(_cfg(robot=url, feedforward=None, run_dir=str(run)), tmp_path / "o")
    assert not (tmp_path / "o").exists()
    # The same run on the arm it was trained for passes the check.
    from cadelac.deploy.runner import check_run_robot

    assert check_run_robot(_cfg(run_dir=str(run)), "panda") == "panda"


def test_cli_refuses_a_panda_run_on_the_fr3(tmp_path: Path) -> None:
    pytest.importorskip("franky_sim", reason="the FR3 URDF ships with franky-sim")
    from typer.testing import CliRunner

    from cadelac_cli.main import app

    run = tmp_path / "panda_run"
    RunDir.create(run, {"epochs": 1}, seed=0, extra={"robot": "panda"})
    args = ["deploy", "--robot", "sim", "--arm", "fr3", "--controller", "cadelac"]
    r = CliRunner().invoke(app, [*args, "--run", str(run), "--out", str(tmp_path / "o")])
    assert r.exit_code != 0 and "refusing to deploy it on 'fr3'" in r.output, r.output
    assert not (tmp_path / "o").exists()


def test_non_loopback_robot_needs_confirmation(tmp_path: Path) -> None:
    asked: list[str] = []

    def no(question: str) -> bool:
        asked.append(question)
        return False

    cfg = _cfg(robot="franky://192.0.2.7", arm="panda")
    with pytest.raises(DeployAborted):
        deploy(cfg, tmp_path / "o", confirm=no)
    assert asked and "192.0.2.7" in asked[0]
    with pytest.raises(DeployAborted):
        deploy(cfg, tmp_path / "o", confirm=None)
    assert not (tmp_path / "o").exists()


def test_dry_run_reads_without_commanding() -> None:
    spec = get_robot("panda")
    robot = MockRobot(spec, nominal=NominalModel(spec), q0=spec.q_home + 0.01)
    out = deploy(_cfg(robot="sim", dry_run=True), None, robot=robot)
    assert out.summary["guard"] == "ok" and robot.sent == []
    assert robot.calls == ["connect", "disconnect"]
    np.testing.assert_allclose(out.summary["q"], spec.q_home + 0.01)


def test_exception_in_the_loop_is_raised_after_logs_are_written(tmp_path: Path) -> None:
    spec = get_robot("panda")
    robot = MockRobot(spec, nominal=NominalModel(spec), fail_at=1500)
    from cadelac.deploy.robots import RobotError

    with pytest.raises(RobotError, match="scripted"):
        deploy(_cfg(robot="sim"), tmp_path / "e", robot=robot)
    res = json.loads((tmp_path / "e" / "eval_results.json").read_text())
    assert res["deploy"]["stop_reason"].startswith("error: RobotError")
    assert robot.calls[-2:] == ["end_control", "disconnect"]


def test_robot_urls() -> None:
    assert parse_robot_url("sim") == ("sim", "")
    assert parse_robot_url("pylibfranka://172.16.0.2") == ("pylibfranka", "172.16.0.2")
    assert parse_robot_url("franky://localhost") == ("franky", "localhost")
    for bad in ("libfranka://x", "franky://", "franky://a/b", "robot"):
        with pytest.raises(ConfigError):
            parse_robot_url(bad)
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("127.0.0.3")
    assert not is_loopback("192.0.2.7")
