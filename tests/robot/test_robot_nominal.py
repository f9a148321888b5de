"""The Pinocchio nominal model obeys rigid-body mechanics.

Every analytic quantity is checked against an independent route: finite differences,
energy balance along an integrated trajectory, or the point-mass formulas for a payload.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest

from cadelac.errors import ConfigError, UnknownRobotError
from cadelac.robot import NominalModel, Payload, RobotSpec, available_robots, get_robot

GRAVITY = np.array([0.0, 0.0, -9.81])  # [m/s²], Pinocchio's default


def random_state(
    spec: RobotSpec, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = rng.uniform(spec.q_lower, spec.q_upper)
    qd = rng.uniform(-2.0, 2.0, spec.nq)
    qdd = rng.uniform(-5.0, 5.0, spec.nq)
    return q, qd, qdd


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def point_jacobian(model: NominalModel, q: np.ndarray, com: np.ndarray) -> np.ndarray:
    """Linear Jacobian (3, nq) of the point ``com`` [m, EE frame]: ``v_p = v_ee + w x (R c)``."""
    J = model.ee_jacobian(q)
    r = model.ee_pose(q).rotation @ com
    return J[:3] - skew(r) @ J[3:]


def central_diff(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, eps: float = 1e-6
) -> np.ndarray:
    """Jacobian of ``f`` at ``x`` by central differences, shape (len(f(x)), len(x))."""
    cols = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = eps
        cols.append((f(x + dx) - f(x - dx)) / (2 * eps))
    return np.stack(cols, axis=1)


# --- registry and spec ------------------------------------------------------------------------
def test_registry_builds_panda_and_refuses_unknown(panda_spec: RobotSpec) -> None:
    assert "panda" in available_robots()
    assert panda_spec.nq == 7
    assert np.all(panda_spec.q_lower < panda_spec.q_home)
    assert np.all(panda_spec.q_home < panda_spec.q_upper)
    with pytest.raises(UnknownRobotError):
        get_robot("no-such-arm")


def test_payload_refuses_negative_mass() -> None:
    with pytest.raises(ConfigError):
        Payload(-0.1)
    with pytest.raises(ConfigError):
        Payload(1.0, (0.0, float("nan"), 0.0))


# --- mass matrix, Coriolis, inverse/forward dynamics --------------------------------------------
def test_mass_matrix_symmetric_positive_definite(panda_nominal: NominalModel) -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, _, _ = random_state(panda_nominal.spec, rng)
        H = panda_nominal.mass_matrix(q)
        np.testing.assert_array_equal(H, H.T)
        assert np.linalg.eigvalsh(H).min() > 1e-4  # [kg·m²]


def test_rnea_aba_round_trip(panda_nominal: NominalModel) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, qd, qdd = random_state(panda_nominal.spec, rng)
        tau = panda_nominal.rnea(q, qd, qdd)
        np.testing.assert_allclose(panda_nominal.aba(q, qd, tau), qdd, atol=1e-9)
        # rnea = H qdd + C qd + g with the separately computed terms.
        H = panda_nominal.mass_matrix(q)
        C = panda_nominal.coriolis_matrix(q, qd)
        g = panda_nominal.gravity(q)
        np.testing.assert_allclose(tau, H @ qdd + C @ qd + g, atol=1e-10)
        np.testing.assert_allclose(panda_nominal.nonlinear_effects(q, qd), C @ qd + g, atol=1e-10)


def test_hdot_minus_2c_is_skew_symmetric(panda_nominal: NominalModel) -> None:
    rng = np.random.default_rng(2)
    eps = 1e-6
    for _ in range(10):
        q, qd, _ = random_state(panda_nominal.spec, rng)
        # dH/dt = dH/dq · qd, by a central difference along qd.
        Hdot = (
            panda_nominal.mass_matrix(q + eps * qd) - panda_nominal.mass_matrix(q - eps * qd)
        ) / (2 * eps)
        N = Hdot - 2 * panda_nominal.coriolis_matrix(q, qd)
        assert np.abs(N + N.T).max() < 1e-7 * max(1.0, np.abs(N).max())


def test_energy_balance_along_integrated_trajectory(panda_nominal: NominalModel) -> None:
    """d/dt (T + V) = qd^T tau; with a constant tau the work is tau^T (q(T) - q(0)).

    RK4 with ABA, dt = 1 ms over 0.5 s; the 4th-order error is far below the tolerance.
    """
    m = panda_nominal
    rng = np.random.default_rng(3)
    q0 = m.spec.q_home.copy()
    qd0 = rng.uniform(-1.0, 1.0, m.nq)
    tau = m.gravity(q0) + rng.uniform(-2.0, 2.0, m.nq)  # roughly holds the arm up

    def f(x: np.ndarray) -> np.ndarray:
        q, qd = x[: m.nq], x[m.nq :]
        return np.concatenate([qd, m.aba(q, qd, tau)])

    def energy(x: np.ndarray) -> float:
        return m.kinetic_energy(x[: m.nq], x[m.nq :]) + m.potential_energy(x[: m.nq])

    x = np.concatenate([q0, qd0])
    dt, steps = 1e-3, 500
    e0 = energy(x)
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    work = float(tau @ (x[: m.nq] - q0))
    assert abs(work) > 0.1  # [J]: the test is not vacuous
    assert energy(x) - e0 == pytest.approx(work, abs=1e-6)


def test_kinetic_energy_is_half_qd_h_qd(panda_nominal: NominalModel) -> None:
    rng = np.random.default_rng(4)
    q, qd, _ = random_state(panda_nominal.spec, rng)
    H = panda_nominal.mass_matrix(q)
    assert panda_nominal.kinetic_energy(q, qd) == pytest.approx(0.5 * qd @ H @ qd, rel=1e-12)


def test_gravity_is_gradient_of_potential(panda_nominal: NominalModel) -> None:
    rng = np.random.default_rng(5)
    q, _, _ = random_state(panda_nominal.spec, rng)
    dV = central_diff(lambda x: np.array([panda_nominal.potential_energy(x)]), q)[0]
    np.testing.assert_allclose(panda_nominal.gravity(q), dV, atol=1e-7)


# --- analytic derivatives vs finite differences --------------------------------------------------
@pytest.mark.parametrize("seed", range(3))
def test_rnea_derivatives_match_finite_differences(panda_nominal: NominalModel, seed: int) -> None:
    m = panda_nominal
    q, qd, qdd = random_state(m.spec, np.random.default_rng(seed))
    d = m.rnea_derivatives(q, qd, qdd)
    fd_q = central_diff(lambda x: m.rnea(x, qd, qdd), q)
    fd_qd = central_diff(lambda x: m.rnea(q, x, qdd), qd)
    fd_qdd = central_diff(lambda x: m.rnea(q, qd, x), qdd)
    np.testing.assert_allclose(d.d_dq, fd_q, atol=1e-6 * max(1.0, np.abs(fd_q).max()))
    np.testing.assert_allclose(d.d_dqd, fd_qd, atol=1e-7)
    np.testing.assert_allclose(d.d_du, fd_qdd, atol=1e-7)
    np.testing.assert_allclose(d.d_du, m.mass_matrix(q), atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_aba_derivatives_match_finite_differences(panda_nominal: NominalModel, seed: int) -> None:
    m = panda_nominal
    rng = np.random.default_rng(10 + seed)
    q, qd, _ = random_state(m.spec, rng)
    tau = m.gravity(q) + rng.uniform(-3.0, 3.0, m.nq)
    d = m.aba_derivatives(q, qd, tau)
    fd_q = central_diff(lambda x: m.aba(x, qd, tau), q)
    fd_qd = central_diff(lambda x: m.aba(q, x, tau), qd)
    fd_tau = central_diff(lambda x: m.aba(q, qd, x), tau)
    # ABA of a light wrist is large and stiff: compare relative to each block's scale.
    for analytic, fd in ((d.d_dq, fd_q), (d.d_dqd, fd_qd), (d.d_du, fd_tau)):
        np.testing.assert_allclose(analytic, fd, atol=1e-5 * np.abs(fd).max())
    np.testing.assert_allclose(d.d_du, np.linalg.inv(m.mass_matrix(q)), rtol=1e-8, atol=1e-8)


# --- payload -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "payload", [Payload(2.5, (0.0, 0.0, 0.0)), Payload(4.0, (0.3, -0.2, 0.1))], ids=str
)
def test_with_payload_adds_point_mass_terms(panda_nominal: NominalModel, payload: Payload) -> None:
    """g_p = g + J_c^T m (-g_vec) and H_p = H + m J_c^T J_c for a point mass at the offset."""
    loaded = panda_nominal.with_payload(payload)
    rng = np.random.default_rng(8)
    for _ in range(5):
        q, qd, qdd = random_state(panda_nominal.spec, rng)
        Jc = point_jacobian(panda_nominal, q, payload.com_array)
        np.testing.assert_allclose(
            loaded.gravity(q),
            panda_nominal.gravity(q) - payload.mass * Jc.T @ GRAVITY,
            atol=1e-10,
        )
        np.testing.assert_allclose(
            loaded.mass_matrix(q),
            panda_nominal.mass_matrix(q) + payload.mass * Jc.T @ Jc,
            atol=1e-10,
        )
        # The attachment must not move the frame: kinematics are unchanged.
        np.testing.assert_allclose(loaded.ee_pose(q).position, panda_nominal.ee_pose(q).position)
        # And the loaded model stays consistent with itself.
        tau = loaded.rnea(q, qd, qdd)
        np.testing.assert_allclose(loaded.aba(q, qd, tau), qdd, atol=1e-9)


def test_point_jacobian_matches_finite_differences(panda_nominal: NominalModel) -> None:
    """The helper used above is itself right: d/dq of p_ee + R c."""
    rng = np.random.default_rng(9)
    q, _, _ = random_state(panda_nominal.spec, rng)
    com = np.array([0.3, -0.2, 0.1])

    def point(x: np.ndarray) -> np.ndarray:
        pose = panda_nominal.ee_pose(x)
        return pose.position + pose.rotation @ com

    np.testing.assert_allclose(
        point_jacobian(panda_nominal, q, com), central_diff(point, q), atol=1e-8
    )


def test_empty_payload_is_the_nominal_model(panda_nominal: NominalModel) -> None:
    same = panda_nominal.with_payload(Payload())
    q = panda_nominal.spec.q_home
    np.testing.assert_array_equal(same.gravity(q), panda_nominal.gravity(q))


# --- kinematics ----------------------------------------------------------------------------------
def test_ee_jacobian_matches_finite_differences(panda_nominal: NominalModel) -> None:
    m = panda_nominal
    rng = np.random.default_rng(10)
    eps = 1e-6
    for _ in range(5):
        q, _, _ = random_state(m.spec, rng)
        J = m.ee_jacobian(q)
        np.testing.assert_allclose(
            J[:3], central_diff(lambda x: m.ee_pose(x).position, q), atol=1e-8
        )
        # Angular rows: R(q + e_i eps) R(q - e_i eps)^T = exp([w_i] 2 eps), world-aligned.
        R = m.ee_pose
        for i in range(m.nq):
            dq = np.zeros(m.nq)
            dq[i] = eps
            w = pin.log3(R(q + dq).rotation @ R(q - dq).rotation.T) / (2 * eps)
            np.testing.assert_allclose(J[3:, i], w, atol=1e-8)


def test_batch_helpers_equal_loops(panda_nominal: NominalModel) -> None:
    m = panda_nominal
    rng = np.random.default_rng(11)
    states = [random_state(m.spec, rng) for _ in range(6)]
    Q, QD, QDD = (np.stack(x) for x in zip(*states, strict=True))
    np.testing.assert_array_equal(m.rnea_batch(Q, QD, QDD), np.stack([m.rnea(*s) for s in states]))
    np.testing.assert_array_equal(m.gravity_batch(Q), np.stack([m.gravity(q) for q in Q]))
    np.testing.assert_array_equal(
        m.ee_position_batch(Q), np.stack([m.ee_pose(q).position for q in Q])
    )


def test_self_motion_direction_leaves_the_flange_still(panda_nominal: NominalModel) -> None:
    rng = np.random.default_rng(5)
    q = panda_nominal.spec.q_home + 0.4 * rng.normal(size=(6, 7))
    n, h = panda_nominal.self_motion_batch(q)
    for i in range(len(q)):
        assert abs(np.linalg.norm(n[i]) - 1.0) < 1e-12 and n[i][0] >= 0.0
        assert np.abs(panda_nominal.ee_jacobian(q[i]) @ n[i]).max() < 1e-10
        assert h[i] == pytest.approx(n[i] @ panda_nominal.mass_matrix(q[i]) @ n[i], rel=1e-12)
    # Joints 1 and 3 coaxial (q2 = 0): the self-motion is their counter-rotation and its
    # inertia an order of magnitude below the usual.
    q0 = panda_nominal.spec.q_home.copy()
    q0[1] = 0.0
    n0, h0 = panda_nominal.self_motion_batch(q0[None])
    np.testing.assert_allclose(np.abs(n0[0]), [2**-0.5, 0, 2**-0.5, 0, 0, 0, 0], atol=1e-9)
    assert h0[0] < 0.2 * np.median(h)
