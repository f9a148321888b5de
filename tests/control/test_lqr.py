"""The data-collection LQR: a stable discrete gain, good unloaded tracking, bounded with payloads.

Tracking bounds asserted here (Panda, 50 Hz, paper excitation, measured values in brackets).
The default (the paper's Q = 100 I) in the realistic world, unloaded: max |q - q_ref| < 0.35 rad
[0.229] and RMS < 0.1 rad [0.070] (its 1 rad/s position pole lets friction drift the joints),
no torque saturated. The project's earlier weights (position 1e4, ``--config deviations``) in
the ideal world: unloaded max < 0.05 rad [0.011] and RMS < 0.01 rad [0.002]; with 4 kg at the
corners of the ±0.3 m CoM cube over 10 s the loop only has to stay bounded (|qd| < 20 rad/s,
finite, not diverged) with every torque inside the limits: a 4 kg point mass 0.3-0.5 m from
the flange needs 12-20 N·m of static wrist torque, above the Panda's 12 N·m wrist limit, so
no controller can track it in every pose.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from cadelac.closed_loop import COLLECT_DIVERGENCE
from cadelac.collect.episode import run_episode
from cadelac.control.lqr import ComputedTorqueLQR, LQRConfig, lqr_gain
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, Payload, RobotSpec
from cadelac.sim import ArmSim, SimConfig
from cadelac.trajectories import sample_excitation

DT = 0.02  # [s], the paper's 50 Hz
#: The project's data-collection weights before issue 13 (``cadelac/configs/deviations.yaml``).
DEVIATIONS = LQRConfig(velocity_weight=100.0, position_weight=1.0e4)


def closed_loop_matrix(nq: int, dt: float, K: np.ndarray) -> np.ndarray:
    eye = np.eye(nq)
    A = np.block([[eye, np.zeros((nq, nq))], [dt * eye, eye]])
    B = np.vstack([dt * eye, 0.5 * dt**2 * eye])
    return A - B @ K


@pytest.mark.parametrize(
    "config",
    [LQRConfig(), DEVIATIONS],
    ids=["default", "deviations"],
)
def test_gain_stabilises_discrete_double_integrator(config: LQRConfig) -> None:
    K = lqr_gain(7, DT, config)
    assert K.shape == (7, 14)
    rho = np.abs(np.linalg.eigvals(closed_loop_matrix(7, DT, K))).max()
    assert rho < 1.0
    # Decoupled: every joint gets the same scalar gains (velocity block, position block).
    np.testing.assert_allclose(K[:, :7], K[0, 0] * np.eye(7), atol=1e-9)
    np.testing.assert_allclose(K[:, 7:], K[0, 7] * np.eye(7), atol=1e-9)
    assert K[0, 0] > 0 and K[0, 7] > 0


def _slowest_rate(config: LQRConfig) -> float:
    """The slowest continuous-time decay rate [1/s] of the closed loop's poles."""
    K = lqr_gain(1, DT, config)
    poles = np.linalg.eigvals(closed_loop_matrix(1, DT, K))
    return float((-np.log(np.abs(poles)) / DT).min())


def test_position_poles_of_the_paper_and_the_deviations() -> None:
    assert LQRConfig() == LQRConfig(velocity_weight=100.0, position_weight=100.0, r_weight=0.05)
    assert 0.5 < _slowest_rate(LQRConfig()) < 2.0  # the paper's Q: about 1 rad/s
    assert _slowest_rate(DEVIATIONS) > 5.0  # position 1e4: near 10 rad/s


@pytest.mark.parametrize("kwargs", [{"r_weight": 0.0}, {"inertia_floor": -1.0}], ids=str)
def test_config_refuses_bad_values(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        LQRConfig(**kwargs)


def test_torque_is_computed_torque_law_and_clamped(panda_nominal: NominalModel) -> None:
    ctrl = ComputedTorqueLQR(panda_nominal, DT, LQRConfig(inertia_floor=0.0))
    q = panda_nominal.spec.q_home
    qd = np.full(7, 0.1)
    q_ref, qd_ref, qdd_ref = q + 0.01, np.zeros(7), np.full(7, 0.2)
    v = qdd_ref - ctrl.K @ np.concatenate([qd - qd_ref, q - q_ref])
    expected = panda_nominal.mass_matrix(q) @ v + panda_nominal.nonlinear_effects(q, qd)
    np.testing.assert_allclose(ctrl(q, qd, q_ref, qd_ref, qdd_ref), expected, atol=1e-9)
    # A huge error saturates every joint exactly at its limit.
    tau = ctrl(q, qd, q_ref + 1.0e3, qd_ref, qdd_ref)
    np.testing.assert_array_equal(np.abs(tau), panda_nominal.spec.tau_limit)


def track(
    spec: RobotSpec,
    nominal: NominalModel,
    payload: Payload,
    seed: int,
    samples: int,
    config: LQRConfig = DEVIATIONS,
    world: str = "ideal",
):  # type: ignore[no-untyped-def]
    if world != "ideal":
        nominal = NominalModel.for_world(spec, world)
    sim = ArmSim(spec, SimConfig(world=world), nominal=nominal)  # type: ignore[arg-type]
    ctrl = ComputedTorqueLQR(nominal, DT, config)
    traj = sample_excitation(spec, np.random.default_rng(seed))
    return run_episode(sim, nominal, ctrl, traj, payload, samples, env_id=0, traj_id=0, seed=seed)


@pytest.mark.parametrize("seed", [0, 1])
def test_default_unloaded_tracking_in_the_realistic_world(
    panda_spec: RobotSpec, panda_nominal: NominalModel, seed: int
) -> None:
    out = track(
        panda_spec, panda_nominal, Payload(), seed, 500, config=LQRConfig(), world="realistic"
    )
    err = out.record.q - out.record.q_ref
    assert np.abs(err).max() < 0.35  # [rad]
    assert np.sqrt((err**2).mean()) < 0.1  # [rad]
    assert not out.diverged
    assert out.saturated_fraction == 0.0


@pytest.mark.parametrize("seed", [0, 1])
def test_unloaded_tracking(panda_spec: RobotSpec, panda_nominal: NominalModel, seed: int) -> None:
    out = track(panda_spec, panda_nominal, Payload(), seed, samples=500)  # 10 s
    err = out.record.q - out.record.q_ref
    assert np.abs(err).max() < 0.05  # [rad]
    assert np.sqrt((err**2).mean()) < 0.01  # [rad]
    assert not out.diverged
    assert out.saturated_fraction == 0.0


CORNERS = [Payload(4.0, (x, y, z)) for x, y, z in itertools.product((-0.3, 0.3), repeat=3)]
_MASSES = np.random.default_rng(5).uniform(0.0, 4.0, 3)
_COMS = np.random.default_rng(6).uniform(-0.3, 0.3, (3, 3))
RANDOM = [
    Payload(float(m), (float(c[0]), float(c[1]), float(c[2])))
    for m, c in zip(_MASSES, _COMS, strict=True)
]
LIGHT = Payload(0.5, (0.05, 0.0, 0.05))


@pytest.mark.parametrize("payload", [*CORNERS, *RANDOM, LIGHT], ids=str)
def test_bounded_with_extreme_payloads(
    panda_spec: RobotSpec, panda_nominal: NominalModel, payload: Payload
) -> None:
    out = track(panda_spec, panda_nominal, payload, seed=0, samples=500)  # 10 s
    rec = out.record
    assert not out.diverged
    for name in ("q", "qd", "tau", "qdd_true"):
        assert np.all(np.isfinite(rec.array(name)))
    assert np.abs(rec.qd).max() < COLLECT_DIVERGENCE.max_speed
    assert np.all(np.abs(rec.tau) <= panda_spec.tau_limit)
    # A light load is still tracked (0.5 kg at 5 cm: measured max error 0.1 rad, on the wrist).
    if payload.mass < 1.0:
        assert np.abs(rec.q - rec.q_ref).max() < 0.2
