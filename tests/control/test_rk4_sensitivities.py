"""The discrete A, B of the RK4 interval against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.control.arm_ode import ArmODE
from cadelac.control.discretisation import rk4_stage_function
from cadelac.control.residual import random_delan_residual
from cadelac.robot import NominalModel, Payload, get_robot


def _fd(F, x: np.ndarray, u: np.ndarray, p: np.ndarray, h: float = 1e-6):
    def xn(x_: np.ndarray, u_: np.ndarray) -> np.ndarray:
        return np.asarray(F(x_, u_, p)[0]).ravel()

    A = np.column_stack([(xn(x + h * e, u) - xn(x - h * e, u)) / (2 * h) for e in np.eye(x.size)])
    B = np.column_stack([(xn(x, u + h * e) - xn(x, u - h * e)) / (2 * h) for e in np.eye(u.size)])
    return A, B


@pytest.fixture(scope="module")
def nominal() -> NominalModel:
    return NominalModel(get_robot("panda"))


@pytest.mark.parametrize("steps", [1, 2])
def test_nominal_rk4_jacobians_match_finite_differences(nominal: NominalModel, steps: int) -> None:
    ode = ArmODE(nominal)
    F = rk4_stage_function(ode.build().ode_jacobian, 0.02, steps)
    rng = np.random.default_rng(0)
    x = np.r_[rng.normal(size=7), nominal.spec.q_home + 0.3 * rng.normal(size=7)]
    u = rng.normal(scale=5, size=7)
    p = ode.layout.pack(tau_ext=rng.normal(size=7), payload=Payload(2.0, (0.0, 0.05, 0.1)))
    _, A, B = (np.asarray(v) for v in F(x, u, p))
    A_fd, B_fd = _fd(F, x, u, p)
    np.testing.assert_allclose(A, A_fd, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(B, B_fd, atol=1e-7, rtol=1e-6)


def test_residual_rk4_jacobians_exact_and_frozen(nominal: NominalModel) -> None:
    ode = ArmODE(nominal, random_delan_residual(seed=1))
    fns = ode.build()
    F = rk4_stage_function(fns.ode_jacobian, 0.02)
    assert fns.residual_jacobian is not None and fns.ode_frozen is not None
    F_frozen = rk4_stage_function(
        fns.ode_jacobian, 0.02, 1, (fns.residual_jacobian, fns.ode_frozen)
    )
    rng = np.random.default_rng(1)
    x = np.r_[rng.normal(size=7), nominal.spec.q_home]
    u = rng.normal(scale=5, size=7)
    p = ode.layout.pack(z=rng.normal(size=10))
    xn, A, B = (np.asarray(v) for v in F(x, u, p))
    A_fd, B_fd = _fd(F, x, u, p)
    np.testing.assert_allclose(A, A_fd, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(B, B_fd, atol=1e-7, rtol=1e-6)
    # Frozen residual Jacobian: same values, sensitivities close but not exact.
    xn_f, A_f, B_f = (np.asarray(v) for v in F_frozen(x, u, p))
    np.testing.assert_allclose(xn_f, xn, atol=1e-12)
    assert np.abs(A_f - A).max() < 0.05 * np.abs(A).max()
    assert np.abs(B_f - B).max() < 0.05 * np.abs(B).max()
