"""A slow policy must not delay the 1 kHz loop (thread and process feed-forward)."""

from typing import Any

import numpy as np
import pytest

from cadelac.deploy.feedforward import (
    FeedForwardError,
    FFResult,
    PolicySpec,
    Sample,
    make_feedforward,
)
from cadelac.deploy.loop import TRACK, LoopConfig, run_loop
from cadelac.deploy.reference import DeployReference
from cadelac.deploy.robots.sim import SimRobot
from cadelac.deploy.safety import SafetyConfig
from cadelac.robot import NominalModel, get_robot
from cadelac.trajectories.sampled import SplineReference

SPEC = get_robot("panda")
NOMINAL = NominalModel(SPEC)


def _ref(duration: float) -> DeployReference:
    t = np.linspace(0.0, duration, 51)
    q = np.tile(SPEC.q_home, (t.size, 1))
    q[:, 0] += 0.2 * np.sin(np.pi * t / duration) ** 2
    return DeployReference("sine", SplineReference(t, q), duration)


def _periods(mode: str, options: dict[str, Any]) -> tuple[np.ndarray, Any]:
    # A generous watchdog: here the policy is slow on purpose.
    safety = SafetyConfig(stale_after=0.3, decay_time=0.2)
    cfg = LoopConfig(approach_min_time=0.1, settle_time=0.2, safety=safety)
    spec = PolicySpec("fake", "panda", factory="fakes:fake", options=options)
    ff = make_feedforward(mode, spec, 7)
    ff.start(SPEC.q_home)
    robot = SimRobot(SPEC, safety, realtime=True)
    try:
        with robot:
            res = run_loop(robot, ff, _ref(1.5), NOMINAL, cfg)
    finally:
        ff.close()
    assert res.completed, res.stop_reason
    per = np.diff(res.cycles["wall"]) * 1e3
    return per, res


@pytest.mark.parametrize(
    ("mode", "options", "slow_ms"),
    [("thread", {"delay": 0.045}, 45.0), ("process", {"busy": 0.045}, 45.0)],
)
def test_slow_policy_does_not_delay_the_loop(mode: str, options: dict, slow_ms: float) -> None:
    per, res = _periods(mode, options)
    # The loop kept its period while every solve took 45 ms (sleeping in a thread, or
    # spinning in Python -- holding a GIL -- in another process): no cycle waited for a
    # solve. No bound on the mean: on a 2-core machine the spinning worker, the other test
    # worker and the loop share the cores, and the preemption that adds (many short delays,
    # seen to raise the mean to 1.7 ms) is as large as what blocking would add (~40 solves
    # of 45 ms over ~1,800 cycles: +1 ms); the long cycles below tell the two apart.
    # Below 1 ms is the loop catching up on its schedule after the OS preempted it (median
    # 0.77 ms seen with two trainings sharing the cores); waiting would lengthen cycles.
    assert 0.5 < np.median(per) < 1.05
    # Catching up only wins back lost time: the loop is never ahead of its 1 kHz schedule
    # (a loop that ran fast would finish early; 2 ms for the first and last wake-ups).
    assert per.sum() > per.size * 1.0 - 2.0, (per.sum(), per.size)
    # A loop that waited for solves would stretch one cycle per solve (~40 in this run) to
    # the solve's length; the OS preempting the loop stretches one that far now and then.
    n_solves = int(np.sum(np.isfinite(res.samples["arrival_wall"])))
    assert np.sum(per > slow_ms * 0.8) <= max(2, n_solves // 10)
    s = res.samples
    lat = (s["arrival_wall"] - s["publish_wall"])[np.isfinite(s["arrival_wall"])] * 1e3
    assert lat.size > 10 and np.median(lat) > slow_ms * 0.9
    # Samples published while the worker was busy were skipped, not queued.
    assert np.sum(~np.isfinite(s["arrival_wall"])) > 0
    track = res.cycles["phase"] == TRACK
    assert np.nanmax(res.cycles["ff_age"][track]) < 0.3


def test_policy_failure_at_start_is_reported() -> None:
    spec = PolicySpec("no-such-policy", "panda")
    for mode in ("thread", "inline"):
        with pytest.raises(FeedForwardError, match="no-such-policy"):
            make_feedforward(mode, spec, 7).start(SPEC.q_home, timeout=30)


def test_thread_transport_round_trip() -> None:
    spec = PolicySpec("fake", "panda", factory="fakes:fake")
    ff = make_feedforward("thread", spec, 7)
    ff.start(SPEC.q_home)
    try:
        z = np.zeros((13, 7))
        refs = np.tile(SPEC.q_home, (13, 1))
        ff.publish(Sample(0, 0.5, SPEC.q_home, np.zeros(7), None, refs, z, z, reset=True))
        got: FFResult | None = None
        for _ in range(2000):
            got = got or ff.poll()
            if got is not None:
                break
            import time

            time.sleep(1e-3)
        assert got is not None and got.k == 0 and got.t == 0.5 and got.status == "ok"
        np.testing.assert_allclose(got.tau, NOMINAL.gravity(SPEC.q_home), atol=1e-9)
        assert ff.poll() is None  # each result is returned once
    finally:
        ff.close()
