"""The MPC's symbolic models against Pinocchio, and the four models agreeing where they must."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cadelac.control.arm_ode import ArmODE, ParameterLayout
from cadelac.control.prediction_models import build_prediction_model
from cadelac.control.residual import ResidualFunctions, random_delan_residual, zero_residual
from cadelac.control.symbolic_rnea import rnea_expression
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, Payload, get_robot


@pytest.fixture(scope="module")
def nominal() -> NominalModel:
    return NominalModel(get_robot("panda"))


@pytest.fixture(scope="module")
def residual() -> ResidualFunctions:
    return random_delan_residual(seed=3)


def _state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return rng.uniform(-2, 2, 7), rng.normal(size=7), rng.normal(scale=5, size=7)


@pytest.mark.parametrize("payload", [Payload(), Payload(2.5, (0.05, -0.1, 0.2))])
def test_symbolic_rnea_matches_pinocchio(nominal: NominalModel, payload: Payload) -> None:
    q, qd, qdd = (ca.SX.sym(n, 7) for n in ("q", "qd", "qdd"))
    m, c = ca.SX.sym("m"), ca.SX.sym("c", 3)
    f = ca.Function(
        "f",
        [q, qd, qdd, m, c],
        [rnea_expression(nominal.model, q, qd, qdd, m, c, nominal.ee_frame_id)],
    )
    oracle = nominal.with_payload(payload)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = _state(rng)
        tau = np.asarray(f(*x, payload.mass, payload.com)).ravel()
        np.testing.assert_allclose(tau, oracle.rnea(*x), atol=1e-10)


def test_ode_and_jacobian_match_pinocchio_aba(nominal: NominalModel) -> None:
    ode = ArmODE(nominal).build().ode_jacobian
    payload = Payload(1.5, (0.0, 0.1, 0.05))
    oracle = nominal.with_payload(payload)
    layout = ParameterLayout(7)
    rng = np.random.default_rng(1)
    for _ in range(3):
        q, qd, u = _state(rng)
        tau_ext = rng.normal(size=7)
        p = layout.pack(tau_ext=tau_ext, payload=payload)
        qdd, dqd, dq, Minv = (np.asarray(v) for v in ode(q, qd, u, p))
        d = oracle.aba_derivatives(q, qd, u + tau_ext)
        np.testing.assert_allclose(qdd.ravel(), oracle.aba(q, qd, u + tau_ext), atol=1e-9)
        np.testing.assert_allclose(dq, d.d_dq, atol=1e-8)
        np.testing.assert_allclose(dqd, d.d_dqd, atol=1e-8)
        np.testing.assert_allclose(Minv, d.d_du, atol=1e-9)


def test_residual_forward_dynamics_solves_the_summed_model(
    nominal: NominalModel, residual: ResidualFunctions
) -> None:
    """(H + H~) qdd = tau - c - g - c~ - g~, with the residual's own four functions."""
    ode = ArmODE(nominal, residual)
    f = ode.build().ode_jacobian
    rng = np.random.default_rng(2)
    z = rng.normal(size=10)
    q, qd, u = _state(rng)
    qdd = np.asarray(f(q, qd, u, ode.layout.pack(z=z))[0]).ravel()
    Ht = np.asarray(residual.H(q, z))
    ct = np.asarray(residual.c(q, qd, z)).ravel()
    gt = np.asarray(residual.g(q, z)).ravel()
    rhs = u - nominal.nonlinear_effects(q, qd) - ct - gt
    np.testing.assert_allclose(qdd, np.linalg.solve(nominal.mass_matrix(q) + Ht, rhs), atol=1e-9)
    # and tau_res is consistent with H~, c~, g~
    tau_r = np.asarray(residual.tau(q, qd, qdd, z)).ravel()
    np.testing.assert_allclose(tau_r, Ht @ qdd + ct + gt, atol=1e-9)


def test_the_four_models_agree_where_they_must(nominal: NominalModel) -> None:
    rng = np.random.default_rng(4)
    q, qd, u = _state(rng)
    models = {
        "nominal": build_prediction_model("nominal", nominal),
        "ekf": build_prediction_model("ekf", nominal),
        "oracle": build_prediction_model("oracle", nominal, payload=Payload()),
        "cadelac": build_prediction_model("cadelac", nominal, residual=zero_residual()),
    }
    ctx = {
        "nominal": {},
        "ekf": {"tau_ext": np.zeros(7)},
        "oracle": {},
        "cadelac": {"z": np.ones(10)},
    }
    out = {}
    for name, m in models.items():
        f = m.ode.build().ode_jacobian
        out[name] = [np.asarray(v) for v in f(q, qd, u, m.parameters(**ctx[name]))]
    for name in ("ekf", "oracle", "cadelac"):
        for a, b in zip(out["nominal"], out[name], strict=True):
            np.testing.assert_allclose(a, b, atol=1e-10)
    # The oracle with a payload is the payload-loaded Pinocchio model.
    pl = Payload(3.0, (0.1, 0.0, 0.1))
    oracle = build_prediction_model("oracle", nominal, payload=pl)
    qdd = np.asarray(oracle.ode.build().ode_jacobian(q, qd, u, oracle.parameters())[0]).ravel()
    np.testing.assert_allclose(qdd, nominal.with_payload(pl).aba(q, qd, u), atol=1e-9)
    np.testing.assert_allclose(
        oracle.gravity_model().gravity(q), nominal.with_payload(pl).gravity(q)
    )


def test_contexts_are_checked(nominal: NominalModel) -> None:
    with pytest.raises(ConfigError):
        build_prediction_model("nominal", nominal).parameters(z=np.zeros(10))
    with pytest.raises(ConfigError):
        build_prediction_model("cadelac", nominal, residual=zero_residual()).parameters()
    with pytest.raises(ConfigError):
        build_prediction_model("cadelac", nominal, residual=zero_residual()).parameters(
            z=np.zeros(3)
        )
    with pytest.raises(ConfigError):
        build_prediction_model("cadelac", nominal)
    with pytest.raises(ConfigError):
        build_prediction_model("ekf", nominal).parameters(tau_ext=np.full(7, np.nan))
    with pytest.raises(ConfigError):
        ResidualFunctions.coerce({"H_res": residual_H_only()})


def residual_H_only() -> ca.Function:
    q, z = ca.SX.sym("q", 7), ca.SX.sym("z", 10)
    return ca.Function("H_res", [q, z], [ca.SX.zeros(7, 7)])


@pytest.mark.parametrize("beta", [0.0, 0.5])
def test_residual_inertia_scale_scales_only_the_learned_inertia(
    nominal: NominalModel, residual: ResidualFunctions, beta: float
) -> None:
    """(H + beta H~) qdd = tau - c - g - c~ - g~; beta = 0 keeps c~ and g~ but drops H~."""
    ode = ArmODE(nominal, residual, inertia_scale=beta)
    f = ode.build().ode_jacobian
    rng = np.random.default_rng(3)
    z = rng.normal(size=10)
    q, qd, u = _state(rng)
    qdd = np.asarray(f(q, qd, u, ode.layout.pack(z=z))[0]).ravel()
    Ht = np.asarray(residual.H(q, z))
    rhs = (
        u
        - nominal.nonlinear_effects(q, qd)
        - np.asarray(residual.c(q, qd, z)).ravel()
        - np.asarray(residual.g(q, z)).ravel()
    )
    np.testing.assert_allclose(
        qdd, np.linalg.solve(nominal.mass_matrix(q) + beta * Ht, rhs), atol=1e-9
    )
    assert ode.fingerprint() != ArmODE(nominal, residual).fingerprint()
