"""The 1 kHz loop on the mock robot: tracking, every safety path, clean stops."""

import os
import signal
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mock_robot import MockRobot

from cadelac.deploy.feedforward import PolicySpec, make_feedforward
from cadelac.deploy.loop import TRACK, LoopConfig, LoopResult, run_loop
from cadelac.deploy.reference import DeployReference, load_reference
from cadelac.deploy.safety import SafetyConfig
from cadelac.robot import NominalModel, get_robot
from cadelac.trajectories.sampled import SplineReference

SPEC = get_robot("panda")
NOMINAL = NominalModel(SPEC)
FAST = LoopConfig(approach_min_time=0.2, settle_time=0.1)


def _sine(duration: float = 1.0, amp: float = 0.3, joint: int = 0) -> DeployReference:
    t = np.linspace(0.0, duration, 101)
    q = np.tile(SPEC.q_home, (t.size, 1))
    q[:, joint] += amp * np.sin(np.pi * t / duration) ** 2
    return DeployReference("sine", SplineReference(t, q), duration)


def _run(
    ref: DeployReference,
    options: dict[str, Any] | None = None,
    *,
    mode: str = "inline",
    config: LoopConfig = FAST,
    robot: MockRobot | None = None,
) -> tuple[LoopResult, MockRobot]:
    robot = robot or MockRobot(SPEC, config.safety, nominal=NOMINAL)
    # The mock arm is the rigid-body model (no rotor inertia): so is the policy's nominal.
    spec = PolicySpec("fake", "panda", factory="fakes:fake", options=options or {}, world="ideal")
    ff = make_feedforward(mode, spec, 7)
    ff.start(ref.evaluate(np.zeros(1))[0][0])
    try:
        with robot:
            return run_loop(robot, ff, ref, NOMINAL, config), robot
    finally:
        ff.close()


def _assert_stopped_cleanly(robot: MockRobot) -> None:
    assert robot.calls[-2:] == ["end_control", "disconnect"]
    sent = np.array(robot.sent)
    assert np.all(np.abs(sent) <= SPEC.tau_limit + 1e-9)
    assert np.all(np.abs(np.diff(sent, axis=0)) <= robot.safety.torque_rate + 1e-9)
    np.testing.assert_allclose(robot.qd, 0.0, atol=robot.safety.stop_velocity)


def test_tracks_and_logs_every_phase() -> None:
    res, robot = _run(_sine())
    assert res.completed and res.stop_reason == "completed" and res.error is None
    c = res.cycles
    assert set(np.unique(c["phase"])) == {0, 1, 2}
    track = c["phase"] == TRACK
    assert track.sum() == 1000
    err = c["q"][track] - c["q_ref"][track]
    assert np.max(np.abs(err)) < 0.05 and np.sqrt(np.mean(err**2)) < 0.01
    np.testing.assert_allclose(c["t"][track][[0, -1]], [0.0, 0.999], atol=1e-9)
    # One MPC sample every 20 cycles in settle and track, all answered (inline).
    s = res.samples
    assert np.all(np.diff(s["cycle"]) == 20) or np.all(np.diff(s["cycle"])[1:] >= 20)
    assert np.all(np.isfinite(s["arrival_wall"]))
    _assert_stopped_cleanly(robot)


def test_approach_moves_smoothly_to_the_start() -> None:
    robot = MockRobot(SPEC, nominal=NOMINAL, q0=SPEC.q_home + 0.2)
    res, _ = _run(_sine(), robot=robot)
    c = res.cycles
    app = c["phase"] == 0
    # Starts where the arm was, ends at the reference's start, never faster than asked.
    np.testing.assert_allclose(c["q_ref"][app][0], SPEC.q_home + 0.2, atol=1e-9)
    np.testing.assert_allclose(c["q_ref"][app][-1], SPEC.q_home, atol=1e-3)
    assert np.max(np.abs(c["qd_ref"][app])) <= FAST.approach_speed + 1e-6
    assert res.completed


def test_torque_over_the_limit_is_clamped_and_rate_limited_then_the_guard_stops() -> None:
    res, robot = _run(_sine(), {"scale": 50.0})
    c = res.cycles
    assert c["clamped"].any() and c["rate_limited"].any()
    assert np.all(np.abs(c["tau_cmd"]) <= SPEC.tau_limit + 1e-9)
    assert np.max(np.abs(c["tau_law"]) - SPEC.tau_limit) > 0  # the law asked for more
    assert not res.completed
    assert res.stop_reason.split(":")[0] in ("velocity-guard", "tracking-guard", "position-guard")
    _assert_stopped_cleanly(robot)


def test_position_guard_stops_before_the_joint_limit() -> None:
    # A reference that runs joint 1 into its limit (run_loop itself does not pre-check).
    ref = _sine(duration=6.0, amp=SPEC.q_max[0] - SPEC.q_home[0] + 0.05)
    res, robot = _run(ref)
    assert res.stop_reason.startswith("position-guard: joint 1")
    assert np.max(res.cycles["q"][:, 0]) < SPEC.q_max[0] - 0.5 * robot.safety.position_margin
    assert np.max(robot.q[0]) < SPEC.q_max[0]
    _assert_stopped_cleanly(robot)


def test_velocity_guard() -> None:
    robot = MockRobot(SPEC, nominal=NOMINAL)
    robot.teleport(SPEC.q_home, np.r_[0.0, 0.0, 0.0, 2.2, 0.0, 0.0, 0.0])
    res, _ = _run(_sine(), robot=robot)
    assert res.stop_reason.startswith("velocity-guard: joint 4")
    _assert_stopped_cleanly(robot)


def test_non_finite_feedforward_stops() -> None:
    res, robot = _run(_sine(), {"nan_after": 10})
    assert res.stop_reason == "non-finite feed-forward from the policy"
    _assert_stopped_cleanly(robot)


def test_robot_exception_stops_and_is_reported() -> None:
    robot = MockRobot(SPEC, nominal=NOMINAL, fail_at=300)
    res, _ = _run(_sine(), robot=robot)
    assert res.stop_reason.startswith("error: RobotError")
    assert res.error is not None
    assert robot.calls[-2:] == ["end_control", "disconnect"]


def test_stale_feedforward_fades_to_zero_then_stops() -> None:
    safety = SafetyConfig(stale_after=0.06, decay_time=0.1)
    cfg = LoopConfig(approach_min_time=0.2, settle_time=0.3, safety=safety)
    robot = MockRobot(SPEC, safety, realtime=True, nominal=NOMINAL)
    res, _ = _run(_sine(2.0), {"hang_after": 20}, mode="thread", config=cfg, robot=robot)
    assert res.stop_reason.startswith("watchdog")
    c = res.cycles
    fading = (c["ff_scale"] > 0.0) & (c["ff_scale"] < 1.0)
    assert fading.sum() > 50  # ~100 ms of linear fade at 1 kHz
    ages = c["ff_age"][fading]
    np.testing.assert_allclose(
        c["ff_scale"][fading], np.clip(1 - (ages - 0.06) / 0.1, 0, 1), atol=1e-9
    )
    assert c["ff_age"][-1] <= 0.16 + 2e-3
    _assert_stopped_cleanly(robot)


def test_ctrl_c_stops_cleanly() -> None:
    robot = MockRobot(SPEC, nominal=NOMINAL, realtime=True)
    threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
    res, _ = _run(_sine(3.0), robot=robot)
    assert res.stop_reason == "interrupted (Ctrl-C)"
    assert 0.5 < res.cycles["t"][-1] - res.cycles["t"][0] < 2.0
    _assert_stopped_cleanly(robot)


def test_payload_events_reach_the_backend(tmp_path: Path) -> None:
    ref = load_reference("pick-place", SPEC, duration=5.5)
    got: list[float] = []
    robot = MockRobot(SPEC, nominal=NOMINAL)
    spec = PolicySpec("fake", "panda", factory="fakes:fake")
    ff = make_feedforward("inline", spec, 7)
    ff.start(SPEC.q_home)
    with robot:
        res = run_loop(robot, ff, ref, NOMINAL, FAST, on_payload=lambda p: got.append(p.mass))
    assert res.completed and got == [3.0]


@pytest.mark.parametrize("stride_dt", [0.0015])
def test_mpc_period_must_be_a_multiple_of_the_cycle(stride_dt: float) -> None:
    from cadelac.errors import ConfigError

    with pytest.raises(ConfigError):
        _run(_sine(), config=LoopConfig(mpc_dt=stride_dt))
