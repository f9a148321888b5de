"""The Fourier excitation (paper eq. 8) stays inside the limits and is self-consistent."""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.errors import ConfigError
from cadelac.robot import RobotSpec
from cadelac.trajectories import PAPER_COEFF_RANGE, ExcitationConfig, sample_excitation

FINE = np.linspace(0.0, 10.0, 20_001)  # 0.5 ms grid over a whole period


def check_within_limits(spec: RobotSpec, cfg: ExcitationConfig, seed: int) -> None:
    traj = sample_excitation(spec, np.random.default_rng(seed), cfg)
    q, qd, _ = traj.evaluate(np.linspace(0.0, cfg.period, 20_001))
    # The generator checks a 501-point grid; the fine grid may peak slightly beyond it, but
    # never by more than 2 % of the margin (measured: < 1e-5 rad over 300 seeds).
    slack = 0.02 * cfg.position_margin
    assert np.all(q >= spec.q_lower + cfg.position_margin - slack)
    assert np.all(q <= spec.q_upper - cfg.position_margin + slack)
    assert np.abs(qd).max() < cfg.qd_limit * 1.001


@pytest.mark.parametrize("seed", range(5))
def test_paper_ranges_respect_limits(panda_spec: RobotSpec, seed: int) -> None:
    check_within_limits(panda_spec, ExcitationConfig(), seed)


def test_derivatives_equal_finite_differences(panda_spec: RobotSpec) -> None:
    traj = sample_excitation(panda_spec, np.random.default_rng(0))
    h = 1e-5
    t = np.linspace(0.0, 10.0, 101)
    q_p, qd_p, _ = traj.evaluate(t + h)
    q_m, qd_m, _ = traj.evaluate(t - h)
    _, qd, qdd = traj.evaluate(t)
    np.testing.assert_allclose(qd, (q_p - q_m) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(qdd, (qd_p - qd_m) / (2 * h), atol=1e-6)


def test_trajectory_is_periodic_and_centred(panda_spec: RobotSpec) -> None:
    traj = sample_excitation(panda_spec, np.random.default_rng(1))
    q, qd, qdd = traj.evaluate(np.array([0.0, traj.period]))
    np.testing.assert_allclose(q[0], q[1], atol=1e-12)
    np.testing.assert_allclose(qd[0], qd[1], atol=1e-12)
    np.testing.assert_allclose(qdd[0], qdd[1], atol=1e-10)
    # The sin and cos terms average to zero over a period: the mean position is q0.
    q_all, _, _ = traj.evaluate(FINE[:-1])
    np.testing.assert_allclose(q_all.mean(axis=0), panda_spec.q_home, atol=1e-10)


def test_coefficients_within_ranges(panda_spec: RobotSpec) -> None:
    traj = sample_excitation(panda_spec, np.random.default_rng(2))
    r = np.asarray(PAPER_COEFF_RANGE)
    assert traj.a.shape == traj.b.shape == (5, 7)
    assert np.all(np.abs(traj.a) <= r) and np.all(np.abs(traj.b) <= r)
    assert len(traj.resampled) == len(traj.rescaled) == 7
    assert min(traj.resampled) >= 1


def test_seeded_reproducibility(panda_spec: RobotSpec) -> None:
    a = sample_excitation(panda_spec, np.random.default_rng(42))
    b = sample_excitation(panda_spec, np.random.default_rng(42))
    c = sample_excitation(panda_spec, np.random.default_rng(43))
    np.testing.assert_array_equal(a.a, b.a)
    np.testing.assert_array_equal(a.b, b.b)
    assert not np.array_equal(a.a, c.a)


def test_rescale_fallback_with_huge_ranges(panda_spec: RobotSpec) -> None:
    cfg = ExcitationConfig(coeff_range=(50.0,) * 7, max_tries=5)
    traj = sample_excitation(panda_spec, np.random.default_rng(3), cfg)
    assert all(traj.rescaled)
    assert traj.resampled == (5,) * 7
    check_within_limits(panda_spec, cfg, seed=3)


def test_custom_q0_and_order(panda_spec: RobotSpec) -> None:
    q0 = panda_spec.q_home + 0.1
    cfg = ExcitationConfig(order=3, period=4.0)
    traj = sample_excitation(panda_spec, np.random.default_rng(4), cfg, q0=q0)
    assert traj.order == 3
    assert traj.omega == pytest.approx(2 * np.pi / 4.0)
    np.testing.assert_array_equal(traj.q0, q0)
    check_within_limits(panda_spec, cfg, seed=4)


@pytest.mark.parametrize(
    "kwargs",
    [{"order": 0}, {"period": 0.0}, {"coeff_range": (-0.1,) * 7}, {"qd_limit": 0.0}],
    ids=str,
)
def test_config_refuses_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        ExcitationConfig(**kwargs)  # type: ignore[arg-type]


def test_refuses_wrong_range_length_and_q0_outside(panda_spec: RobotSpec) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError):
        sample_excitation(panda_spec, rng, ExcitationConfig(coeff_range=(0.1,) * 6))
    with pytest.raises(ConfigError):
        sample_excitation(panda_spec, rng, q0=panda_spec.q_upper)
