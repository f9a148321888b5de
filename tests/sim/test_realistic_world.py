"""The realistic world: the identified joint model in MuJoCo, the rotor inertia in the nominal.

Unloaded and with friction switched off, MuJoCo's dynamics equal the nominal model with
armature (Pinocchio's ``model.armature``) to round-off; damping and Coulomb friction are the
only difference, joint limits act as constraints and the actuators saturate at the spec's
torque limits.
"""

from __future__ import annotations

import math

import casadi as ca
import mujoco
import numpy as np
import pytest

from cadelac.control.symbolic_rnea import rnea_expression
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, RobotSpec
from cadelac.robot.joints import FR3_JOINT_DYNAMICS, JointDynamics
from cadelac.sim import ArmSim, SimConfig


@pytest.fixture(scope="module")
def nominal_a(panda_spec: RobotSpec) -> NominalModel:
    return NominalModel(panda_spec, armature=True)


@pytest.fixture()
def world(panda_spec: RobotSpec) -> ArmSim:
    return ArmSim(panda_spec, SimConfig(world="realistic"), seed=0)


def _states(spec: RobotSpec, n: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    lo, hi = spec.q_lower + 0.2, spec.q_upper - 0.2  # away from the limit constraints
    return [
        (rng.uniform(lo, hi), rng.uniform(-2, 2, spec.nq), rng.uniform(-5, 5, spec.nq))
        for _ in range(n)
    ]


def _frictionless(sim: ArmSim) -> ArmSim:
    sim.model.dof_damping[:] = 0.0
    sim.model.dof_frictionloss[:] = 0.0
    return sim


def test_nominal_armature_is_the_spec_rotor_inertia(
    panda_spec: RobotSpec, panda_nominal: NominalModel, nominal_a: NominalModel
) -> None:
    q = panda_spec.q_home
    dH = nominal_a.mass_matrix(q) - panda_nominal.mass_matrix(q)
    np.testing.assert_allclose(dH, np.diag(panda_spec.joint_dynamics.armature), atol=1e-12)
    assert nominal_a.with_payload(nominal_a.payload).has_armature


def test_symbolic_rnea_includes_the_armature(nominal_a: NominalModel) -> None:
    nq = nominal_a.nq
    q, qd, qdd = (ca.SX.sym(n, nq) for n in ("q", "qd", "qdd"))
    f = ca.Function("id", [q, qd, qdd], [rnea_expression(nominal_a.model, q, qd, qdd)])
    for x in _states(nominal_a.spec, 10, seed=1):
        got = np.asarray(f(*x)).ravel()
        np.testing.assert_allclose(got, nominal_a.rnea(*x), rtol=1e-10, atol=1e-10)


def test_frictionless_world_is_the_nominal_with_armature(
    world: ArmSim, nominal_a: NominalModel
) -> None:
    sim = _frictionless(world)
    spec = nominal_a.spec
    for q, qd, qdd in _states(spec, 20, seed=2):
        sim.data.qpos[:], sim.data.qvel[:], sim.data.qacc[:] = q, qd, qdd
        mujoco.mj_inverse(sim.model, sim.data)
        want = nominal_a.rnea(q, qd, qdd)
        assert np.abs(sim.data.qfrc_inverse - want).max() < 1e-9 * max(np.abs(want).max(), 1)
        # Forward: inside the torque limits the acceleration is the nominal ABA's.
        tau = np.clip(want, -0.9 * spec.tau_limit, 0.9 * spec.tau_limit)
        sim.reset(q, qd)
        np.testing.assert_allclose(sim.step(tau, substeps=1), nominal_a.aba(q, qd, tau), atol=1e-8)


@pytest.mark.parametrize("scale", [0.0, 2.5])
def test_friction_scale_scales_the_identified_joint_model(
    panda_spec: RobotSpec, scale: float
) -> None:
    sim = ArmSim(panda_spec, SimConfig(friction_scale=scale, joint_damping=0.1), seed=0)
    joints = panda_spec.joint_dynamics
    np.testing.assert_allclose(sim.model.dof_damping, scale * np.asarray(joints.damping) + 0.1)
    np.testing.assert_allclose(sim.model.dof_frictionloss, scale * np.asarray(joints.frictionloss))
    np.testing.assert_allclose(sim.model.dof_armature, joints.armature)  # the rotor stays


def test_damping_is_the_only_difference_without_coulomb_friction(
    world: ArmSim, nominal_a: NominalModel
) -> None:
    world.model.dof_frictionloss[:] = 0.0
    d = np.asarray(nominal_a.spec.joint_dynamics.damping)
    q, qd, _ = _states(nominal_a.spec, 1, seed=3)[0]
    tau = nominal_a.rnea(q, qd, np.zeros(7))
    world.reset(q, qd)
    # Euler applies damping implicitly in MuJoCo; check the explicit forward dynamics.
    world.data.ctrl[:] = tau
    mujoco.mj_forward(world.model, world.data)
    np.testing.assert_allclose(world.data.qacc, nominal_a.aba(q, qd, tau - d * qd), atol=1e-8)


def test_coulomb_friction_holds_a_small_torque(world: ArmSim, nominal_a: NominalModel) -> None:
    # At rest, a torque below frictionloss on top of gravity compensation does not move the arm.
    spec = nominal_a.spec
    q = spec.q_home.copy()
    f = np.asarray(spec.joint_dynamics.frictionloss)
    tau = nominal_a.rnea(q, np.zeros(7), np.zeros(7)) + 0.5 * f
    world.reset(q)
    for _ in range(200):
        world.step(tau, substeps=1)
    assert np.abs(world.q - q).max() < 2e-3  # soft friction constraint: a slow creep only


def test_actuators_saturate_at_the_torque_limit(world: ArmSim, panda_spec: RobotSpec) -> None:
    q = panda_spec.q_home
    world.reset(q)
    a_max = world.step(panda_spec.tau_limit, substeps=1)
    world.reset(q)
    a_over = world.step(3.0 * panda_spec.tau_limit, substeps=1)
    np.testing.assert_allclose(a_over, a_max, atol=1e-9)


def test_joint_limit_is_a_constraint(world: ArmSim, nominal_a: NominalModel) -> None:
    spec = nominal_a.spec
    q = spec.q_home.copy()
    q[3] = spec.q_upper[3] - 0.05  # joint 4 just below its upper limit (-0.0698 rad)
    world.reset(q)
    push = np.zeros(7)
    push[3] = 20.0
    for _ in range(1000):  # 1 s at 1 ms
        g = nominal_a.rnea(world.q, np.zeros(7), np.zeros(7))
        world.step(g + push, substeps=1)
    assert world.q[3] < spec.q_upper[3] + 0.02


def test_ideal_world_is_unchanged(panda_spec: RobotSpec, panda_nominal: NominalModel) -> None:
    sim = ArmSim(panda_spec, SimConfig(world="ideal"), nominal=panda_nominal)
    assert np.all(sim.model.dof_armature == 0) and np.all(sim.model.dof_damping == 0)
    assert not np.any(sim.model.jnt_limited[:7])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"frictionloss": (-1.0,) * 7}, "frictionloss[0] must be >= 0"),
        ({"armature": (0.1,) * 8}, "one value per joint"),
        ({"damping": (math.nan,) * 7}, "damping[0] must be a finite number, got NaN"),
    ],
)
def test_bad_joint_dynamics_are_refused(kwargs: dict, message: str) -> None:
    values = {
        "armature": FR3_JOINT_DYNAMICS.armature,
        "damping": FR3_JOINT_DYNAMICS.damping,
        "frictionloss": FR3_JOINT_DYNAMICS.frictionloss,
        **kwargs,
    }
    with pytest.raises(ConfigError) as info:
        JointDynamics(**values)
    assert message in str(info.value)


def test_world_setting_is_checked() -> None:
    with pytest.raises(ConfigError, match="world must be one of 'ideal', 'realistic'"):
        SimConfig(world="franka")  # type: ignore[arg-type]


def test_sensor_noise_defaults_follow_the_world() -> None:
    assert SimConfig().world == "realistic"
    assert (SimConfig().q_noise_std, SimConfig().qd_noise_std) == (1e-4, 5e-3)
    assert (SimConfig(world="ideal").q_noise_std, SimConfig(world="ideal").qd_noise_std) == (0, 0)
    assert SimConfig(qd_noise_std=0.0).qd_noise_std == 0.0  # an explicit value wins


def test_nominal_for_world(panda_spec: RobotSpec) -> None:
    assert NominalModel.for_world(panda_spec, "realistic").has_armature
    assert not NominalModel.for_world(panda_spec, "ideal").has_armature


def test_collect_world_flag_is_recorded(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from typer.testing import CliRunner

    from cadelac.io import validate_dataset
    from cadelac_cli.main import app

    out = tmp_path / "d.h5"
    args = ["collect", "--out", str(out), "--envs", "1", "--trajs", "1", "--duration", "0.2"]
    r = CliRunner().invoke(app, [*args, "--world", "ideal", "--workers", "1"])
    assert r.exit_code == 0, r.output
    attrs = validate_dataset(out)
    assert attrs.world == "ideal" and attrs.config["sim"]["q_noise_std"] == 0.0
    r = CliRunner().invoke(app, [*args, "--world", "franka", "--force"])
    assert r.exit_code == 2 and "sim.world must be one of 'ideal', 'realistic'" in r.output
