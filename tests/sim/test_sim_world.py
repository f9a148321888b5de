"""The MuJoCo world agrees with the Pinocchio model it was generated from.

Without payload MuJoCo's inverse dynamics equals ``NominalModel.rnea`` to round-off; with a
payload set at run time it equals ``nominal.with_payload(p)``; ``step`` is a zero-order hold
that returns the forward-dynamics acceleration at the start of the period.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, Payload, RobotSpec
from cadelac.sim import ArmSim, SimConfig

PAYLOADS = [Payload(1.0, (0.0, 0.0, 0.05)), Payload(4.0, (0.3, -0.3, 0.3))]


@pytest.fixture(scope="module")
def sim(panda_spec: RobotSpec, panda_nominal: NominalModel) -> ArmSim:
    return ArmSim(panda_spec, SimConfig(world="ideal"), nominal=panda_nominal, seed=0)


def mj_inverse(sim: ArmSim, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """MuJoCo's inverse dynamics ``qfrc_inverse`` [N·m] at (q, qd, qdd)."""
    sim.data.qpos[:] = q
    sim.data.qvel[:] = qd
    sim.data.qacc[:] = qdd
    mujoco.mj_inverse(sim.model, sim.data)
    return sim.data.qfrc_inverse.copy()


def random_states(spec: RobotSpec, n: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    return [
        (
            rng.uniform(spec.q_lower, spec.q_upper),
            rng.uniform(-2.0, 2.0, spec.nq),
            rng.uniform(-5.0, 5.0, spec.nq),
        )
        for _ in range(n)
    ]


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-9))


def test_inverse_dynamics_matches_nominal_without_payload(
    sim: ArmSim, panda_nominal: NominalModel
) -> None:
    sim.reset(panda_nominal.spec.q_home)
    for q, qd, qdd in random_states(panda_nominal.spec, 20, seed=0):
        assert rel_err(mj_inverse(sim, q, qd, qdd), panda_nominal.rnea(q, qd, qdd)) < 1e-9


@pytest.mark.parametrize("payload", PAYLOADS, ids=str)
def test_inverse_dynamics_matches_loaded_model(
    sim: ArmSim, panda_nominal: NominalModel, payload: Payload
) -> None:
    loaded = panda_nominal.with_payload(payload)
    sim.reset(panda_nominal.spec.q_home, payload=payload)
    for q, qd, qdd in random_states(panda_nominal.spec, 10, seed=1):
        tau = mj_inverse(sim, q, qd, qdd)
        assert rel_err(tau, loaded.rnea(q, qd, qdd)) < 1e-9
        # Not vacuous: the payload changes the torques noticeably.
        assert np.abs(tau - panda_nominal.rnea(q, qd, qdd)).max() > 0.1


def test_step_returns_forward_dynamics_and_payload_change_takes_effect(
    sim: ArmSim, panda_nominal: NominalModel
) -> None:
    payload = PAYLOADS[1]
    loaded = panda_nominal.with_payload(payload)
    rng = np.random.default_rng(2)
    sim.reset(panda_nominal.spec.q_home, rng.uniform(-0.5, 0.5, 7))
    for k in range(6):
        if k == 3:
            sim.set_payload(payload)  # mid-episode: a pick
        model = loaded if k >= 3 else panda_nominal
        q, qd = sim.q, sim.qd
        tau = model.gravity(q) + rng.uniform(-1.0, 1.0, 7)
        qdd = sim.step(tau)
        np.testing.assert_allclose(qdd, model.aba(q, qd, tau), rtol=1e-9, atol=1e-9)
    assert sim.payload == payload
    sim.set_payload(Payload())  # a drop
    q, qd = sim.q, sim.qd
    tau = panda_nominal.gravity(q)
    np.testing.assert_allclose(sim.step(tau), panda_nominal.aba(q, qd, tau), atol=1e-9)


@pytest.mark.parametrize("integrator", ["Euler", "RK4", "implicitfast"])
def test_step_acceleration_for_every_integrator(
    panda_spec: RobotSpec, panda_nominal: NominalModel, integrator: str
) -> None:
    # RK4 used to return the last Runge-Kutta stage's acceleration instead of the start's.
    sim = ArmSim(panda_spec, SimConfig(world="ideal", integrator=integrator), nominal=panda_nominal)
    q, qd, _ = random_states(panda_spec, 1, seed=3)[0]
    tau = np.full(7, 0.5)
    sim.reset(q, qd)
    np.testing.assert_allclose(sim.step(tau), panda_nominal.aba(q, qd, tau), atol=1e-9)


def test_zero_order_hold_substeps_and_time(
    panda_spec: RobotSpec, panda_nominal: NominalModel
) -> None:
    cfg = SimConfig(world="ideal", physics_dt=1e-3, control_dt=0.02)
    assert cfg.substeps == 20
    sim = ArmSim(panda_spec, cfg, nominal=panda_nominal)
    ref = ArmSim(panda_spec, cfg, nominal=panda_nominal)
    q0 = panda_spec.q_home
    sim.reset(q0)
    ref.reset(q0)
    tau = panda_nominal.gravity(q0) + 0.3
    for k in range(1, 4):
        sim.step(tau)
        assert sim.time == pytest.approx(k * 0.02, abs=1e-12)
    # The same torque held over 60 single physics steps gives the same state.
    ref.data.ctrl[:] = tau
    for _ in range(60):
        mujoco.mj_step(ref.model, ref.data)
    np.testing.assert_array_equal(sim.q, ref.q)
    np.testing.assert_array_equal(sim.qd, ref.qd)
    # An explicit substep count overrides the control period.
    sim.step(tau, substeps=5)
    assert sim.time == pytest.approx(0.065, abs=1e-12)


def test_gravity_compensation_holds_the_arm(sim: ArmSim, panda_nominal: NominalModel) -> None:
    q0 = panda_nominal.spec.q_home
    sim.reset(q0)
    for _ in range(25):  # 0.5 s
        sim.step(panda_nominal.gravity(sim.q))
    assert np.abs(sim.q - q0).max() < 1e-6
    assert sim.is_finite()


def test_measurement_noise(panda_spec: RobotSpec, panda_nominal: NominalModel) -> None:
    exact = ArmSim(panda_spec, SimConfig(world="ideal"), nominal=panda_nominal, seed=0)
    exact.reset(panda_spec.q_home, np.full(7, 0.1))
    m = exact.measure()
    np.testing.assert_array_equal(m.q, exact.q)
    np.testing.assert_array_equal(m.qd, exact.qd)

    cfg = SimConfig(world="ideal", q_noise_std=0.01, qd_noise_std=0.05)
    noisy = ArmSim(panda_spec, cfg, nominal=panda_nominal, seed=1)
    noisy.reset(panda_spec.q_home, np.full(7, 0.1))
    samples = [noisy.measure() for _ in range(2000)]
    eq = np.stack([s.q for s in samples]) - noisy.q
    eqd = np.stack([s.qd for s in samples]) - noisy.qd
    # 14 000 draws per channel: the sample std is within ~1 % of the true one.
    assert eq.std() == pytest.approx(0.01, rel=0.05)
    assert eqd.std() == pytest.approx(0.05, rel=0.05)
    assert abs(eq.mean()) < 1e-3
    # The true state is untouched by measuring.
    np.testing.assert_array_equal(noisy.q, panda_spec.q_home)


def test_measurement_noise_is_seeded(panda_spec: RobotSpec, panda_nominal: NominalModel) -> None:
    cfg = SimConfig(world="ideal", q_noise_std=0.01)
    a, b = (ArmSim(panda_spec, cfg, nominal=panda_nominal, seed=7) for _ in range(2))
    a.reset(panda_spec.q_home)
    b.reset(panda_spec.q_home)
    np.testing.assert_array_equal(a.measure().q, b.measure().q)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"physics_dt": 0.0},
        {"control_dt": -0.02},
        {"control_dt": 0.0025},  # not a whole multiple of 1 ms
        {"control_dt": 5e-4},  # shorter than the physics step
        {"integrator": "Verlet"},
        {"q_noise_std": -1e-3},
        {"qd_noise_std": -1e-3},
        {"joint_damping": -0.1},
        {"joint_frictionloss": -0.1},
        {"friction_scale": -1.0},
        {"friction_scale": float("nan")},
        {"friction_scale": 0.0, "world": "ideal"},  # the ideal world has nothing to scale
    ],
    ids=str,
)
def test_sim_config_refuses_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        SimConfig(**kwargs)  # type: ignore[arg-type]


def test_unmodelled_damping_is_not_in_the_nominal_model(
    panda_spec: RobotSpec, panda_nominal: NominalModel
) -> None:
    """Viscous damping adds ``-b qd`` to the true acceleration's torque balance."""
    b = 0.5
    sim = ArmSim(panda_spec, SimConfig(world="ideal", joint_damping=b), nominal=panda_nominal)
    q, qd, _ = random_states(panda_spec, 1, seed=4)[0]
    tau = panda_nominal.gravity(q)
    sim.reset(q, qd)
    np.testing.assert_allclose(sim.step(tau), panda_nominal.aba(q, qd, tau - b * qd), atol=1e-9)
