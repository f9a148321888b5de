"""Torque clamp and rate limit, state guards, the feed-forward watchdog."""

import numpy as np
import pytest

from cadelac.deploy.safety import (
    SafetyConfig,
    SafetyLimits,
    StateGuard,
    TorqueShaper,
    UnsafeCommandError,
    Watchdog,
)
from cadelac.errors import ConfigError
from cadelac.robot import get_robot


def test_shaper_clamps_then_rate_limits() -> None:
    shaper = TorqueShaper(np.array([87.0, 12.0]), 1.0)
    out = shaper(np.array([200.0, -0.5]))
    assert out.clamped and not out.rate_limited
    np.testing.assert_allclose(out.tau, [87.0, -0.5])
    out = shaper(np.array([0.0, 5.0]))
    assert out.rate_limited
    np.testing.assert_allclose(out.tau, [86.0, 0.5])
    shaper.reset(np.zeros(2))
    out = shaper(np.array([100.0, -100.0]))
    assert out.clamped and out.rate_limited
    np.testing.assert_allclose(out.tau, [1.0, -1.0])


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.array([0.0, np.inf]), np.zeros(3)])
def test_shaper_refuses_non_finite_or_misshaped(bad: np.ndarray) -> None:
    with pytest.raises(UnsafeCommandError):
        TorqueShaper(np.ones(2), 1.0)(bad)


def test_guard_stops_before_position_and_velocity_limits() -> None:
    spec = get_robot("panda")
    cfg = SafetyConfig(position_margin=0.1, lookahead=0.05, velocity_fraction=0.9)
    lim = SafetyLimits.for_robot(spec, cfg)
    guard = StateGuard(lim)
    q, z = spec.q_home.copy(), np.zeros(7)
    assert guard.check(q, z, q) is None
    near = q.copy()
    near[0] = spec.q_max[0] - 0.05  # inside the margin, still inside the hardware limit
    assert str(guard.check(near, z, near)).startswith("position-guard: joint 1")
    heading = q.copy()
    heading[0] = spec.q_max[0] - 0.12
    qd = z.copy()
    qd[0] = 1.0  # 0.05 s lookahead crosses into the margin
    assert str(guard.check(heading, qd, heading)).startswith("position-guard")
    fast = z.copy()
    fast[3] = 0.95 * 2.175
    assert str(guard.check(q, fast, q)).startswith("velocity-guard: joint 4")
    off = q.copy()
    off[2] += cfg.max_tracking_error + 0.01
    assert str(guard.check(off, z, q)).startswith("tracking-guard: joint 3")
    assert str(guard.check(np.full(7, np.nan), z, q)).startswith("state-guard")


def test_watchdog_fades_linearly_then_expires() -> None:
    w = Watchdog(stale_after=0.06, decay_time=0.1)
    assert w.scale(0.0) == 1.0 and w.scale(0.06) == 1.0
    assert w.scale(0.11) == pytest.approx(0.5)
    assert w.scale(0.2) == 0.0 and w.scale(np.inf) == 0.0
    assert not w.expired(0.16) and w.expired(0.161)


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        SafetyConfig(torque_fraction=1.5)
    with pytest.raises(ConfigError):
        SafetyConfig(torque_rate=0.0)
    with pytest.raises(ConfigError):
        SafetyLimits.for_robot(get_robot("panda"), SafetyConfig(position_margin=2.0))
