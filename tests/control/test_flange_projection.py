"""The flange projection of the residual: exact for payloads, consistent in every path."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cadelac.control.arm_ode import ArmODE
from cadelac.control.residual import ResidualFunctions, random_delan_residual
from cadelac.control.symbolic_rnea import (
    flange_projector_expression,
    last_joint_jacobian_expression,
)
from cadelac.robot import NominalModel, Payload, get_robot


@pytest.fixture(scope="module")
def nominal() -> NominalModel:
    return NominalModel(get_robot("panda"))


def _P(nominal: NominalModel) -> ca.Function:
    q = ca.SX.sym("q", nominal.nq)
    return ca.Function("P", [q], [flange_projector_expression(nominal.model, q)])


def test_symbolic_jacobian_matches_pinocchio_and_p_projects(nominal: NominalModel) -> None:
    q = ca.SX.sym("q", 7)
    J_fn = ca.Function("J", [q], [last_joint_jacobian_expression(nominal.model, q)])
    P_fn = _P(nominal)
    rng = np.random.default_rng(0)
    for _ in range(4):
        qv = rng.uniform(-1.5, 1.5, 7)
        J_ee = nominal.ee_jacobian(qv)
        # Same row space as the EE Jacobian: the projector onto range(J^T) is the same.
        P_ref = J_ee.T @ np.linalg.solve(J_ee @ J_ee.T, J_ee)
        P = np.array(P_fn(qv))
        np.testing.assert_allclose(P, P_ref, atol=1e-5)
        np.testing.assert_allclose(P, P.T, atol=1e-12)
        np.testing.assert_allclose(P @ P, P, atol=1e-6)  # (the 1e-9 damping)
        assert abs(np.trace(P) - 6.0) < 1e-5  # rank 6 on the 7-DOF arm
        assert np.array(J_fn(qv)).shape == (6, 7)


def test_payload_dynamics_are_invariant_under_the_projection(nominal: NominalModel) -> None:
    P_fn = _P(nominal)
    loaded = nominal.with_payload(Payload(2.5, (0.03, -0.02, 0.12)))
    rng = np.random.default_rng(1)
    for _ in range(4):
        q, qd, qdd = rng.uniform(-1.5, 1.5, 7), rng.normal(size=7), rng.normal(size=7)
        P = np.array(P_fn(q))
        dH = loaded.mass_matrix(q) - nominal.mass_matrix(q)
        dtau = loaded.rnea(q, qd, qdd) - nominal.rnea(q, qd, qdd)
        np.testing.assert_allclose(P @ dH @ P, dH, atol=1e-7 * np.abs(dH).max())
        np.testing.assert_allclose(P @ dtau, dtau, atol=1e-7 * np.abs(dtau).max())


def test_projected_residual_is_p_tau_of_p_a(nominal: NominalModel) -> None:
    res = ResidualFunctions.coerce(random_delan_residual(seed=3), "constant")
    ode = ArmODE(nominal, res, inertia_scale=0.7, flange_projection=True)
    f = ode.residual_torque_function()
    P_fn = _P(nominal)
    rng = np.random.default_rng(2)
    q, qd, a, z = rng.normal(size=7), rng.normal(size=7), rng.normal(size=7), rng.normal(size=10)
    P = np.array(P_fn(q))
    expected = P @ np.array(res.tau(q, qd, 0.7 * P @ a, z)).ravel()
    np.testing.assert_allclose(np.array(f(q, qd, a, z)).ravel(), expected, atol=1e-10)
    # The model's inertia beta P H~ P stays positive semidefinite; the fingerprint differs.
    H = np.array(res.H(q, z))
    assert np.linalg.eigvalsh(P @ H @ P).min() > -1e-12
    assert ode.fingerprint() != ArmODE(nominal, res, inertia_scale=0.7).fingerprint()
