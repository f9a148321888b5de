"""``cadelac deploy`` refuses every bad setting, output and option before anything connects
or starts, and a deploy that ends on a fault keeps its logs and its real stop reason."""

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mock_robot import MockRobot
from typer.testing import CliRunner

from cadelac.deploy import DeployConfig, LoopConfig, deploy
from cadelac.deploy.feedforward import FeedForwardError, PolicySpec, make_feedforward
from cadelac.deploy.loop import run_loop
from cadelac.deploy.reference import load_reference
from cadelac.deploy.robots.sim import SimRobot
from cadelac.deploy.safety import SafetyConfig
from cadelac.errors import ConfigError, RunDirError
from cadelac.io.rundir import RunDir
from cadelac.robot import NominalModel, get_robot
from cadelac_cli.main import app

SPEC = get_robot("panda")
NOMINAL = NominalModel(SPEC)
FAKE = "fakes:fake"
FAST = LoopConfig(approach_min_time=0.2, settle_time=0.1)


class _Started(AssertionError):
    """Something started although the inputs were invalid."""


@pytest.fixture
def nothing_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if a robot is built or a policy started."""

    def robot(*a: Any, **k: Any) -> None:
        raise _Started("a robot backend was built")

    def feedforward(*a: Any, **k: Any) -> None:
        raise _Started("the feed-forward was started")

    monkeypatch.setattr("cadelac.deploy.runner.make_robot", robot)
    monkeypatch.setattr("cadelac.deploy.runner.make_feedforward", feedforward)


def _one_line_refusal(args: list[str]) -> str:
    r = CliRunner().invoke(app, ["deploy", *args])
    assert r.exit_code == 2, r.output
    assert not isinstance(r.exception, _Started), r.exception
    assert "Traceback" not in r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output
    return lines[0]


FLOAT_FLAGS = {
    "--position-margin": ["0.6", "-0.01"],
    "--torque-rate": ["1.5", "0", "-0.5"],
    "--stale-after": ["1.5", "-0.01"],
    "--time-scale": ["0.5", "-1", "1000"],
    "--duration": ["0", "-1", "1e9"],
}
CLI_CASES = [
    (flag, value)
    for flag, bad in FLOAT_FLAGS.items()
    for value in ["nan", "inf", "-inf", "NaN", *bad]
] + [("--episode", "-1"), ("--episode", "100000"), ("--seed", "-1"), ("--seed", str(2**40))]


@pytest.mark.parametrize(("flag", "value"), CLI_CASES)
def test_cli_refuses_bad_numbers_before_anything_starts(
    flag: str, value: str, nothing_starts: None, tmp_path: Path
) -> None:
    out = tmp_path / "o"
    line = _one_line_refusal(
        ["--robot", "sim", "--controller", "nominal", flag, value, "--out", str(out)]
    )
    name = flag[2:].replace("-", "_")
    assert name in line
    if value.lower() == "nan":
        assert "NaN" in line
    elif value.endswith("inf"):
        assert "inf" in line
    assert not out.exists()


def test_cli_refuses_nan_also_for_a_real_robot_url(nothing_starts: None) -> None:
    """The reported bug: every check passed up to "connecting" with a robot URL."""
    line = _one_line_refusal(
        ["--robot", "pylibfranka://192.0.2.7", "--position-margin", "nan", "--yes"]
    )
    assert "position_margin" in line and "NaN" in line


def _ramp_to(tmp_path: Path, joint: int, target: float, duration: float = 4.0) -> Path:
    """A reference from home that drives ``joint`` (0-based) to ``target``, at rest at both
    ends (the reported case: joint 4 to +0.240 rad, its hard limit is -0.0698)."""
    t = np.linspace(0.0, duration, 31)
    q = np.tile(SPEC.q_home, (t.size, 1))
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    q[:, joint] = SPEC.q_home[joint] + s * (target - SPEC.q_home[joint])
    path = tmp_path / "leaves.npz"
    np.savez(path, t=t, q=q)
    return path


def test_reference_leaving_the_joint_limits_is_refused_up_front(
    tmp_path: Path, nothing_starts: None
) -> None:
    ref = str(_ramp_to(tmp_path, 3, 0.24))
    base = ["--robot", "sim", "--controller", "nominal", "--reference", ref]
    line = _one_line_refusal([*base, "--position-margin", "nan"])
    assert "NaN" in line
    line = _one_line_refusal(base)
    assert "joint 4 goes above the guarded limit" in line
    line = _one_line_refusal([*base, "--position-margin", "0"])
    assert "joint 4 goes above the guarded limit" in line


def test_position_guard_stops_a_reference_leaving_the_limits_in_the_sim(tmp_path: Path) -> None:
    """With the pre-run check bypassed (run_loop directly), the position guard stops the arm
    inside the joint limit: the reported run went 0.31 rad past it and "completed"."""
    ref = load_reference(str(_ramp_to(tmp_path, 3, 0.24)), SPEC)
    safety = SafetyConfig()
    robot = SimRobot(SPEC, safety, realtime=False)
    spec = PolicySpec("fake", "panda", factory=FAKE)
    ff = make_feedforward("inline", spec, 7)
    ff.start(ref.evaluate(np.zeros(1))[0][0])
    try:
        with robot:
            res = run_loop(robot, ff, ref, NOMINAL, FAST)
    finally:
        ff.close()
    assert not res.completed and res.stop_reason.startswith("position-guard: joint 4"), (
        res.stop_reason
    )
    q4 = res.cycles["q"][:, 3]
    assert np.max(q4) < SPEC.q_upper[3]  # never past the hard limit
    assert np.max(q4) < SPEC.q_upper[3] - safety.position_margin + 0.02


# --------------------------------------------------------------------------- outputs


def _cfg(**kw: Any) -> DeployConfig:
    base: dict[str, Any] = dict(
        robot="sim",
        controller="fake",
        factory=FAKE,
        reference="pick-place",
        duration=0.3,
        feedforward="inline",
        loop=FAST,
    )
    base.update(kw)
    return DeployConfig(**base)


def _mock() -> MockRobot:
    return MockRobot(SPEC, nominal=NOMINAL)


def test_out_that_is_a_file_is_refused_before_anything_connects(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    robot = _mock()
    with pytest.raises(RunDirError, match="is a file"):
        deploy(_cfg(), f, robot=robot)
    with pytest.raises(RunDirError, match="is a file"):
        deploy(_cfg(), f / "sub", robot=robot)
    assert robot.calls == [] and f.read_text() == "x"


def test_existing_results_need_force(tmp_path: Path) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "loop.h5").write_text("old")
    robot = _mock()
    with pytest.raises(RunDirError, match="--force"):
        deploy(_cfg(), out, robot=robot)
    assert robot.calls == []
    res = deploy(_cfg(), out, robot=robot, force=True)
    assert res.summary["deploy"]["completed"] and (out / "eval_results.json").is_file()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_read_only_out_is_refused(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    robot = _mock()
    try:
        for out in (ro, ro / "new"):
            with pytest.raises(RunDirError, match="not writable"):
                deploy(_cfg(), out, robot=robot)
    finally:
        ro.chmod(0o700)
    assert robot.calls == []


def test_unwritable_out_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The writability probe (a real file system refusal, as on a read-only mount) stops the
    deploy before anything connects, and leaves nothing behind."""
    import tempfile

    def refuse(*a: Any, **k: Any) -> str:
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", refuse)  # the probe of io/paths.py
    robot = _mock()
    with pytest.raises(RunDirError, match="Read-only file system"):
        deploy(_cfg(), tmp_path / "o", robot=robot)
    assert robot.calls == [] and not (tmp_path / "o").exists()


def test_config_that_cannot_be_stored_is_refused_before_the_run(tmp_path: Path) -> None:
    robot = _mock()
    with pytest.raises(ConfigError, match="JSON"):
        deploy(_cfg(options={"scale": float("nan")}), tmp_path / "o", robot=robot)
    with pytest.raises(ConfigError, match="cannot be saved"):
        deploy(_cfg(options={"scale": object()}), tmp_path / "o", robot=robot)
    assert robot.calls == [] and not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- policy options


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (
            ["--controller", "nominal", "-o", "foo=1"],
            "unknown --option 'foo' for nominal; valid: mpc",
        ),
        (["--controller", "lqr", "-o", "mpc={}"], "valid: lqr"),
        (["--controller", "nominal", "-o", "mpc={bogus: 1}"], "unknown --option mpc key 'bogus'"),
        (["--controller", "nominal", "-o", "mpc={horizon: 3}"], "horizon and dt are the deploy"),
        (["--controller", "nominal", "-o", "mpc=3"], "must be a mapping"),
        (["--controller", "nominal", "-o", "z_cutoff_hz=2"], "valid: mpc"),
        (["--controller", "cadelac", "-o", "z_cutoff_hz=.nan"], "z_cutoff_hz"),
        (["--controller", "cadelac", "-o", "z_cutoff_hz=100"], "z_cutoff_hz must be in"),
        (["--controller", "cadelac", "-o", "context=payload"], "needs the simulator's true"),
        (["--controller", "cadelac"], "needs --run DIR"),
        (["--controller", "no-such"], "unknown controller 'no-such'; available:"),
    ],
)
def test_cli_refuses_bad_policy_options_up_front(
    args: list[str], expect: str, nothing_starts: None, tmp_path: Path
) -> None:
    line = _one_line_refusal(
        ["--robot", "sim", "--time-scale", "1.5", *args, "--out", str(tmp_path / "o")]
    )
    assert expect in line, line


def test_cli_refuses_a_run_without_checkpoint_before_the_policy_starts(
    tmp_path: Path, nothing_starts: None
) -> None:
    run = tmp_path / "run"
    RunDir.create(run, {"robot": "panda", "epochs": 1}, seed=0)
    line = _one_line_refusal(
        [
            "--robot",
            "sim",
            "--controller",
            "cadelac",
            "--run",
            str(run),
            "--time-scale",
            "1.5",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert "no 'best' checkpoint" in line


def test_policy_failure_in_the_worker_process_is_one_line() -> None:
    """A policy that fails in the spawned worker: one line naming the failure; the worker's
    traceback is kept in ``details``, not printed."""
    spec = PolicySpec("fake", "panda", factory=FAKE, options={"delay": "abc"})
    ff = make_feedforward("process", spec, 7)
    with pytest.raises(FeedForwardError) as info:
        ff.start(SPEC.q_home, timeout=60)
    msg = str(info.value)
    assert "\n" not in msg and "Traceback" not in msg
    assert msg.startswith("the policy 'fake' failed to start: ValueError:"), msg
    assert info.value.details is not None and "Traceback" in info.value.details


# --------------------------------------------------------------------------- faults


class _GlitchRobot(MockRobot):
    """A mock whose velocity reading turns NaN after ``at`` cycles: the guard stops the loop,
    then the controlled stop cannot damp a NaN speed and raises UnsafeCommandError."""

    def __init__(self, *a: Any, at: int = 400, **k: Any) -> None:
        super().__init__(*a, **k)
        self.at = at

    def _read_state(self) -> Any:
        st = super()._read_state()
        if self.cycles >= self.at:
            return st._replace(qd=np.full(self.spec.nq, np.nan))
        return st


def test_cli_fault_keeps_the_logs_and_shows_the_stop_reason(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    built: list[_GlitchRobot] = []

    def make(url: Any, spec: Any, safety: Any, **k: Any) -> _GlitchRobot:
        built.append(_GlitchRobot(spec, safety, nominal=NominalModel(spec)))
        return built[0]

    monkeypatch.setattr("cadelac.deploy.runner.make_robot", make)
    out = tmp_path / "o"
    args = ["deploy", "--robot", "sim", "--controller", "lqr", "--reference", "pick-place"]
    r = CliRunner().invoke(app, [*args, "--duration", "1", "--out", str(out)])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output
    assert "stop: state-guard: non-finite joint state" in r.output
    assert "UnsafeCommandError" in r.output  # the failed stop is shown, not hidden
    res = json.loads((out / "eval_results.json").read_text())
    assert res["deploy"]["stop_reason"] == "state-guard: non-finite joint state"
    assert "UnsafeCommandError" in res["deploy"]["error"]
    assert (out / "deploy_summary.json").is_file() and (out / "loop.h5").is_file()
    assert built[0].calls[-2:] == ["end_control", "disconnect"]


def test_cli_loop_exception_exits_1_with_logs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def make(url: Any, spec: Any, safety: Any, **k: Any) -> MockRobot:
        return MockRobot(spec, safety, nominal=NominalModel(spec), fail_at=300)

    monkeypatch.setattr("cadelac.deploy.runner.make_robot", make)
    out = tmp_path / "o"
    args = ["deploy", "--robot", "sim", "--controller", "lqr", "--reference", "pick-place"]
    r = CliRunner().invoke(app, [*args, "--duration", "1", "--out", str(out)])
    assert r.exit_code == 1, r.output
    assert "stop: error: RobotError: mock: scripted communication fault" in r.output
    assert "Traceback" not in r.output and (out / "eval_results.json").is_file()


def test_a_log_that_cannot_be_written_keeps_the_others(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*a: Any, **k: Any) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("cadelac.deploy.runner.write_log", broken)
    out = tmp_path / "o"
    res = deploy(_cfg(), out, robot=_mock(), raise_on_error=False)
    assert len(res.write_errors) == 2 and "No space left" in res.write_errors[0]
    assert json.loads((out / "eval_results.json").read_text())["deploy"]["completed"]
    with pytest.raises(RunDirError, match="logs were not all written"):
        deploy(_cfg(), tmp_path / "p", robot=_mock())


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["--set", "loop.safety.position_margin=nan"], "loop.safety.position_margin"),
        (["--set", "loop.safety.torque_rate=.inf"], "loop.safety.torque_rate"),
        (["--set", "loop.safety.stale_after=-.inf"], "loop.safety.stale_after"),
        (["--set", "loop.kp=[1, 2, 3, 4, 5, 6, .nan]"], "loop.kp[6]"),
        (["--set", "loop.kd=[1, 2]"], "one value per joint"),
        (["--set", "loop.mpc_dt=0.0015"], "not a multiple"),
        (["--set", "loop.bogus=1"], "unknown key 'bogus' in loop; valid: kp, kd"),
        (["--set", "payload=[.nan, [0, 0, 0]]"], "payload[0]"),
        (["--set", "realtime='no'"], "realtime must be true or false"),
        (["--set", "time_scale=abc"], "time_scale must be a finite number, got the text"),
    ],
)
def test_cli_set_and_config_are_checked_like_flags(
    args: list[str], expect: str, nothing_starts: None, tmp_path: Path
) -> None:
    # (--time-scale skips fitting the scale, which would print a line; the flag would
    # override a --set time_scale.)
    scale = [] if "time_scale" in args[-1] else ["--time-scale", "1.5"]
    line = _one_line_refusal(
        ["--controller", "nominal", *scale, *args, "--out", str(tmp_path / "o")]
    )
    assert expect in line, line
    if "nan" in args[-1]:
        assert "NaN" in line
    cfg = tmp_path / "c.yaml"
    key, _, value = args[-1].partition("=")
    parts = key.split(".")
    text = "".join(f"{'  ' * i}{p}:\n" for i, p in enumerate(parts[:-1]))
    cfg.write_text(text + f"{'  ' * (len(parts) - 1)}{parts[-1]}: {value}\n")
    line = _one_line_refusal(
        [
            "--controller",
            "nominal",
            *scale,
            "--config",
            str(cfg),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert expect in line, line


def test_flags_override_set_and_config(tmp_path: Path, nothing_starts: None) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("loop:\n  safety:\n    position_margin: .nan\n")
    # The flag's valid value replaces the file's NaN; the run then gets as far as the
    # (patched) robot, past every check.
    r = CliRunner().invoke(
        app,
        [
            "deploy",
            "--controller",
            "nominal",
            "--time-scale",
            "1.5",
            "--config",
            str(cfg),
            "--position-margin",
            "0.1",
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert isinstance(r.exception, _Started), r.output
