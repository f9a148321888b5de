"""The swinging payload: a passive, damped 2-DOF pendulum below the end-effector.

Physics checked against closed forms: with its hinges locked the bob is a rigid point mass
at ``(0, 0, L)`` in the EE frame; its mass-matrix block is ``m L²``, its gravity torque
``m g L sin θ`` and its damping ``c = 2 ζ m L² ω_n``; released with the arm held it rings at
``ω_d = ω_n sqrt(1 - ζ²)`` and decays as ``exp(-ζ ω_n t)``. Without a mass, or without the
option, the world is exactly the plain arm.
"""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, Payload, RobotSpec
from cadelac.sim import ArmSim, SimConfig
from cadelac.sim.mjcf import build_mjcf
from cadelac.sim.pendulum import PendulumPayload, rigid_equivalent

G = 9.81


def mj_inverse_arm(sim: ArmSim, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """MuJoCo's inverse dynamics of the arm's joints with the pendulum's hinges locked."""
    sim.data.qvel[:] = 0.0
    sim.data.qacc[:] = 0.0
    sim.data.qpos[: sim.nq] = q
    sim.data.qvel[: sim.nq] = qd
    sim.data.qacc[: sim.nq] = qdd
    mujoco.mj_inverse(sim.model, sim.data)
    return sim.data.qfrc_inverse[: sim.nq].copy()


@pytest.fixture(scope="module")
def swing_sim(panda_spec: RobotSpec, panda_nominal: NominalModel) -> ArmSim:
    return ArmSim(panda_spec, SimConfig(world="ideal", pendulum=True), nominal=panda_nominal)


def test_mjcf_without_pendulum_is_unchanged(panda_nominal: NominalModel) -> None:
    m, ee = panda_nominal.model, panda_nominal.ee_frame_id
    plain = build_mjcf(m, ee)
    assert build_mjcf(m, ee, pendulum=False) == plain
    assert "pendulum" not in plain
    assert "pendulum_x" in build_mjcf(m, ee, pendulum=True)
    assert ArmSim(panda_nominal.spec, SimConfig(world="ideal"), nominal=panda_nominal).model.nq == 7


def test_massless_pendulum_leaves_the_arm_nominal(
    swing_sim: ArmSim, panda_nominal: NominalModel
) -> None:
    assert swing_sim.model.nq == 9 and swing_sim.nq == 7
    rng = np.random.default_rng(0)
    spec = panda_nominal.spec
    swing_sim.reset(spec.q_home)
    assert swing_sim.q.shape == (7,) and swing_sim.qd.shape == (7,)
    for _ in range(10):
        q = rng.uniform(spec.q_lower, spec.q_upper)
        qd, qdd = rng.uniform(-2, 2, 7), rng.uniform(-5, 5, 7)
        np.testing.assert_allclose(
            mj_inverse_arm(swing_sim, q, qd, qdd), panda_nominal.rnea(q, qd, qdd), atol=1e-9
        )
    q, qd = rng.uniform(spec.q_lower, spec.q_upper), rng.uniform(-1, 1, 7)
    swing_sim.reset(q, qd)
    tau = panda_nominal.gravity(q) + 0.5
    np.testing.assert_allclose(swing_sim.step(tau), panda_nominal.aba(q, qd, tau), atol=1e-9)


def test_locked_pendulum_is_a_rigid_mass_at_its_length(
    swing_sim: ArmSim, panda_nominal: NominalModel
) -> None:
    p = PendulumPayload(2.0, length=0.15)
    rigid = panda_nominal.with_payload(Payload(2.0, (0.0, 0.0, 0.15)))
    spec = panda_nominal.spec
    swing_sim.reset(spec.q_home, pendulum=p)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(spec.q_lower, spec.q_upper)
        qd, qdd = rng.uniform(-2, 2, 7), rng.uniform(-5, 5, 7)
        tau = mj_inverse_arm(swing_sim, q, qd, qdd)
        np.testing.assert_allclose(tau, rigid.rnea(q, qd, qdd), atol=1e-9)
        assert np.abs(tau - panda_nominal.rnea(q, qd, qdd)).max() > 0.5  # not vacuous


def test_hinge_inertia_gravity_and_damping(swing_sim: ArmSim, panda_nominal: NominalModel) -> None:
    m, L, zeta = 2.0, 0.15, 0.3
    p = PendulumPayload(m, length=L, damping_ratio=zeta)
    assert p.natural_frequency == pytest.approx(np.sqrt(G / L))
    assert p.damping == pytest.approx(2 * zeta * m * L**2 * np.sqrt(G / L))
    swing_sim.reset(panda_nominal.spec.q_home, pendulum=p)  # EE z axis points down here
    d, model = swing_sim.data, swing_sim.model
    theta, theta_d = 0.2, 0.7
    d.qpos[7] = theta
    d.qvel[7] = theta_d
    mujoco.mj_forward(model, d)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    assert M[7, 7] == pytest.approx(m * L**2, rel=1e-9)
    # Centrifugal terms vanish on a hinge's own axis: the bias is gravity alone.
    assert d.qfrc_bias[7] == pytest.approx(m * G * L * np.sin(theta), rel=1e-9)
    assert d.qfrc_passive[7] == pytest.approx(-p.damping * theta_d, rel=1e-12)
    # The arm's own state is the 7 joints; the hinge angles are reported apart.
    np.testing.assert_allclose(swing_sim.pendulum_angles(), [theta, 0.0])


def test_released_pendulum_rings_at_its_damped_frequency(
    panda_spec: RobotSpec, panda_nominal: NominalModel
) -> None:
    p = PendulumPayload(2.0, length=0.15, damping_ratio=0.05)
    sim = ArmSim(
        panda_spec, SimConfig(world="ideal", pendulum=True, integrator="RK4"), nominal=panda_nominal
    )
    sim.reset(panda_spec.q_home, pendulum=p)
    sim.model.dof_armature[:7] = 1e7  # hold the arm still: the pivot is then fixed
    sim.data.qpos[7] = 0.05
    dt, steps = 1e-3, 3000
    theta = np.empty(steps)
    tau = panda_nominal.with_payload(p.as_rigid()).gravity(panda_spec.q_home)
    for k in range(steps):
        sim.step(tau, substeps=1)
        theta[k] = sim.data.qpos[7]
    assert np.abs(sim.q - panda_spec.q_home).max() < 1e-5
    t = (np.arange(steps) + 1) * dt
    # Period from the downward zero crossings (linear interpolation between samples).
    i = np.flatnonzero((theta[:-1] > 0) & (theta[1:] <= 0))
    crossings = t[i] + dt * theta[i] / (theta[i] - theta[i + 1])
    w_n = p.natural_frequency
    period = 2 * np.pi / (w_n * np.sqrt(1 - p.damping_ratio**2))
    assert np.diff(crossings).mean() == pytest.approx(period, rel=2e-3)
    # Amplitude decay: successive maxima shrink by exp(-ζ ω_n T).
    peaks = [theta[a:b].max() for a, b in itertools.pairwise(i)]
    ratio = np.exp(np.mean(np.diff(np.log(peaks))))
    assert ratio == pytest.approx(np.exp(-p.damping_ratio * w_n * period), rel=0.01)


def test_rigid_equivalent_puts_the_bob_at_the_pivot() -> None:
    p = PendulumPayload(2.0, pivot=(0.0, 0.0, 0.02))
    assert p.as_rigid() == Payload(2.0, (0.0, 0.0, 0.02))
    both = rigid_equivalent(Payload(1.0, (0.3, 0.0, 0.0)), p)
    assert both.mass == 3.0
    np.testing.assert_allclose(both.com, (0.1, 0.0, 2.0 * 0.02 / 3.0))
    assert rigid_equivalent(Payload(1.0), None) == Payload(1.0)
    assert rigid_equivalent(Payload(1.0), PendulumPayload(0.0)) == Payload(1.0)


@pytest.mark.parametrize(
    "kwargs",
    [{"mass": -1.0}, {"mass": 1.0, "length": 0.0}, {"mass": 1.0, "damping_ratio": -0.1}],
    ids=str,
)
def test_pendulum_refuses_bad_values(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        PendulumPayload(**kwargs)  # type: ignore[arg-type]


def test_plain_world_refuses_a_massive_pendulum(
    panda_spec: RobotSpec, panda_nominal: NominalModel
) -> None:
    sim = ArmSim(panda_spec, SimConfig(world="ideal"), nominal=panda_nominal)
    sim.set_pendulum(None)  # nothing to clear: fine
    sim.set_pendulum(PendulumPayload(0.0))
    with pytest.raises(ConfigError, match="pendulum=True"):
        sim.reset(panda_spec.q_home, pendulum=PendulumPayload(1.0))
    np.testing.assert_array_equal(sim.pendulum_angles(), np.zeros(2))
