"""Torque clamp and rate limit, state guards, the feed-forward watchdog."""

from typing import Any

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


# --------------------------------------------------------------------------- config layer

NAN, INF = float("nan"), float("inf")


def _kw(name: str, value: Any) -> dict[str, Any]:
    return {name: value}


# (field, a value in range, values out of range besides NaN/±inf)
SAFETY_FIELDS = [
    ("torque_fraction", 0.5, [0.0, -0.1, 1.01]),
    ("torque_rate", 0.5, [0.0, -1.0, 1.01]),
    ("position_margin", 0.1, [-0.01, 0.51]),
    ("lookahead", 0.1, [-0.01, 0.6]),
    ("velocity_fraction", 0.5, [0.0, 1.01]),
    ("max_tracking_error", 0.2, [0.0, 1.5]),
    ("stale_after", 0.1, [-0.01, 1.01]),
    ("decay_time", 0.1, [-0.01, 1.01]),
    ("stop_velocity", 0.01, [0.0, 0.6]),
    ("stop_timeout", 1.0, [0.0, 11.0]),
]


def _cases(fields: list[tuple[str, Any, list[Any]]]) -> list[tuple[str, Any]]:
    return [(n, v) for n, _, bad in fields for v in [NAN, INF, -INF, *bad]]


@pytest.mark.parametrize(("name", "value"), _cases(SAFETY_FIELDS))
def test_safety_config_refuses_non_finite_and_out_of_range(name: str, value: float) -> None:
    with pytest.raises(ConfigError, match=name) as info:
        SafetyConfig(**_kw(name, value))
    if value != value:
        assert "NaN" in str(info.value)
    elif abs(value) == INF:
        assert "inf" in str(info.value)


@pytest.mark.parametrize(("name", "good", "_bad"), SAFETY_FIELDS)
def test_safety_config_accepts_values_in_range(name: str, good: float, _bad: list) -> None:
    assert getattr(SafetyConfig(**_kw(name, good)), name) == good


@pytest.mark.parametrize(
    "damping", [(NAN,) * 7, (1.0,) * 6 + (INF,), (-1.0,) * 7, (101.0,) * 7, ()]
)
def test_stop_damping_is_checked_per_joint(damping: tuple) -> None:
    with pytest.raises(ConfigError, match="stop_damping"):
        SafetyConfig(stop_damping=damping)


LOOP_FIELDS = [
    ("mpc_dt", 0.01, [0.0, -0.02, 0.2]),
    ("horizon", 5, [0, -1, 201, 1.5]),
    ("approach_speed", 0.5, [0.0, 1.5]),
    ("approach_min_time", 0.5, [-1.0, 61.0]),
    ("settle_time", 0.1, [-0.1, 61.0]),
]


@pytest.mark.parametrize(("name", "value"), _cases(LOOP_FIELDS))
def test_loop_config_refuses_non_finite_and_out_of_range(name: str, value: float) -> None:
    from cadelac.deploy.loop import LoopConfig

    with pytest.raises(ConfigError, match=name):
        LoopConfig(**_kw(name, value))


@pytest.mark.parametrize("name", ["kp", "kd", "approach_kp", "approach_kd"])
@pytest.mark.parametrize("value", [NAN, INF, -1.0, 1e4])
def test_loop_gains_are_checked_per_joint(name: str, value: float) -> None:
    from cadelac.deploy.loop import LoopConfig

    gains = list(getattr(LoopConfig(), name))
    gains[3] = value
    with pytest.raises(ConfigError, match=rf"{name}\[3\]"):
        LoopConfig(**_kw(name, tuple(gains)))
    with pytest.raises(ConfigError, match="one value per joint"):
        LoopConfig(**_kw(name, getattr(LoopConfig(), name)[:6]))


DEPLOY_FIELDS: list[tuple[str, Any, list[Any]]] = [
    ("time_scale", 2.0, [0.5, -1.0, 101.0]),
    ("duration", 1.0, [0.0, -1.0, 1e9]),
    ("episode", 1, [-1, 10_001, 1.5]),
    ("seed", 3, [-1, 2**32]),
]


@pytest.mark.parametrize(("name", "value"), _cases(DEPLOY_FIELDS))
def test_deploy_config_refuses_non_finite_and_out_of_range(name: str, value: float) -> None:
    from cadelac.deploy import DeployConfig

    with pytest.raises(ConfigError, match=name):
        DeployConfig(**{name: value})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "payload",
    [
        (NAN, (0.0, 0.0, 0.0)),
        (1.0, (0.0, INF, 0.0)),
        (-1.0, (0, 0, 0)),
        (11.0, (0, 0, 0)),
        (1.0, (0.0, 0.0, 0.6)),
    ],
)
def test_deploy_payload_is_checked(payload: tuple) -> None:
    from cadelac.deploy import DeployConfig

    with pytest.raises(ConfigError, match="payload"):
        DeployConfig(payload=payload)


def test_a_nested_nan_is_refused_through_every_config_level() -> None:
    from cadelac.config import from_mapping
    from cadelac.deploy import DeployConfig

    with pytest.raises(ConfigError, match=r"loop\.safety\.position_margin.*NaN"):
        from_mapping(DeployConfig, {"loop": {"safety": {"position_margin": "nan"}}})


# --------------------------------------------------------------------------- library layer


def _limits(**kw: object) -> SafetyLimits:
    base: dict[str, object] = dict(
        tau_max=np.full(7, 10.0),
        dtau_max=0.5,
        q_lo=np.full(7, -1.0),
        q_hi=np.full(7, 1.0),
        qd_max=np.full(7, 2.0),
        max_tracking_error=0.3,
        lookahead=0.05,
    )
    base.update(kw)
    return SafetyLimits(**base)  # type: ignore[arg-type]


def _with(name: str, value: float) -> np.ndarray:
    a = np.full(7, {"tau_max": 10.0, "q_lo": -1.0, "q_hi": 1.0, "qd_max": 2.0}[name])
    a[2] = value
    return a


@pytest.mark.parametrize(
    ("name", "value"),
    [
        *[(n, v) for n in ("tau_max", "q_lo", "q_hi", "qd_max") for v in (NAN, INF, -INF)],
        ("tau_max", 0.0),
        ("qd_max", -1.0),
        ("q_lo", 1.5),  # above q_hi: an empty range
        *[("dtau_max", v) for v in (NAN, INF, 0.0, -0.5, 1.5)],
        *[("max_tracking_error", v) for v in (NAN, INF, 0.0, 2.0)],
        *[("lookahead", v) for v in (NAN, INF, -0.1, 1.0)],
    ],
)
def test_safety_limits_refuse_non_finite_or_out_of_range(name: str, value: float) -> None:
    arg = _with(name, value) if name in ("tau_max", "q_lo", "q_hi", "qd_max") else value
    with pytest.raises(ConfigError):
        _limits(**{name: arg})


def test_safety_limits_are_read_only_copies() -> None:
    q_hi = np.full(7, 1.0)
    lim = _limits(q_hi=q_hi)
    q_hi[:] = np.nan  # the caller's array changes; the limits do not
    assert np.all(lim.q_hi == 1.0)
    with pytest.raises(ValueError):
        lim.q_hi[0] = np.nan
    with pytest.raises(ConfigError, match="shape"):
        _limits(q_hi=np.ones(6))


def test_for_robot_rechecks_a_config_altered_after_construction() -> None:
    """Defence in depth: a SafetyConfig whose field was forced to NaN (bypassing its own
    check) still cannot produce NaN limits."""
    spec = get_robot("panda")
    for name in ("position_margin", "torque_fraction", "velocity_fraction", "torque_rate"):
        cfg = SafetyConfig()
        object.__setattr__(cfg, name, np.nan)
        with pytest.raises(ConfigError, match="NaN"):
            SafetyLimits.for_robot(spec, cfg)


@pytest.mark.parametrize(
    ("tau_max", "rate"),
    [
        (np.full(2, np.nan), 0.5),
        (np.array([1.0, np.inf]), 0.5),
        (np.array([1.0, 0.0]), 0.5),
        (np.ones(2), np.nan),
        (np.ones(2), np.inf),
        (np.ones(2), 0.0),
        (np.ones(2), 1.5),
    ],
)
def test_shaper_refuses_non_finite_limits(tau_max: np.ndarray, rate: float) -> None:
    with pytest.raises(ConfigError):
        TorqueShaper(tau_max, rate)


def test_shaped_torque_never_exceeds_the_limits() -> None:
    rng = np.random.default_rng(0)
    tau_max = np.array([87.0, 87.0, 12.0])
    shaper = TorqueShaper(tau_max, 0.9)
    shaper.reset(np.zeros(3))
    prev = np.zeros(3)
    for _ in range(500):
        out = shaper(rng.normal(0.0, 200.0, 3)).tau
        assert np.all(np.abs(out) <= tau_max) and np.all(np.abs(out - prev) <= 0.9 + 1e-12)
        prev = out
    with pytest.raises(UnsafeCommandError):
        shaper.reset(np.array([0.0, np.nan, 0.0]))


def test_guard_trips_on_nan_anywhere() -> None:
    guard = StateGuard(_limits())
    z = np.zeros(7)
    assert guard.check(z, z, z) is None
    for q, qd, ref in ((z + np.nan, z, z), (z, z + np.inf, z), (z, z, z + np.nan)):
        assert guard.check(q, qd, ref) is not None
    assert str(guard.check(np.zeros(6), np.zeros(6), None)).startswith("state-guard")
    with pytest.raises(ConfigError):
        StateGuard(SafetyConfig())  # type: ignore[arg-type]


def test_guard_with_limits_forced_to_nan_still_trips() -> None:
    """Even limits corrupted after their checks (object.__setattr__) never pass a state:
    every comparison is "inside the admissible set", which NaN never is."""
    lim = _limits()
    for name in ("q_lo", "q_hi", "qd_max"):
        object.__setattr__(lim, name, np.full(7, np.nan))
    object.__setattr__(lim, "max_tracking_error", np.nan)
    z = np.zeros(7)
    assert guard_reason(lim, z) is not None


def guard_reason(lim: SafetyLimits, q: np.ndarray) -> str | None:
    return StateGuard(lim).check(q, np.zeros_like(q), q)


@pytest.mark.parametrize(
    ("stale", "decay"),
    [(NAN, 0.1), (0.06, NAN), (INF, 0.1), (0.06, INF), (-0.1, 0.1), (0.06, -0.1), (2.0, 0.1)],
)
def test_watchdog_refuses_non_finite_settings(stale: float, decay: float) -> None:
    with pytest.raises(ConfigError):
        Watchdog(stale, decay)


def test_watchdog_nan_age_is_expired_never_fresh() -> None:
    w = Watchdog(0.06, 0.1)
    assert w.scale(np.nan) == 0.0 and w.expired(np.nan)
    assert w.scale(-np.inf) == 0.0
