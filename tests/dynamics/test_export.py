"""The CasADi export reproduces the torch model: values and Jacobians to ~1e-6."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
import torch

from cadelac.dynamics import ContextualDeLaN, ModelConfig, delan_weights, export_residual

CFG = ModelConfig()


@pytest.fixture(scope="module", params=["none", "viscous_coulomb"])
def model(request: pytest.FixtureRequest) -> ContextualDeLaN:
    """The paper's residual, and the same with the friction term (random gains)."""
    torch.manual_seed(0)
    m = ContextualDeLaN(dataclasses.replace(CFG, friction=request.param))
    g = torch.Generator().manual_seed(21)
    with torch.no_grad():
        for p in m.delan.parameters():
            p.add_(0.4 * torch.randn(p.shape, generator=g))
    m.delan.potential_scale.fill_(7.0)
    return m.double().requires_grad_(False)


def _points(n: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    return [
        (rng.uniform(-2, 2, 7), rng.normal(size=7), rng.normal(size=7), rng.normal(size=10))
        for _ in range(n)
    ]


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.asarray(x, dtype=np.float64))[None]


def test_functions_have_named_inputs_and_outputs(model: ContextualDeLaN) -> None:
    ex = export_residual(model)
    assert ex.tau_res.name_in() == ["q", "qd", "qdd", "z"] and ex.tau_res.name_out() == ["tau"]
    assert ex.H_res.name_in() == ["q", "z"] and ex.H_res.name_out() == ["H"]
    assert ex.c_res.name_in() == ["q", "qd", "z"] and ex.c_res.name_out() == ["c"]
    assert ex.g_res.name_in() == ["q", "z"] and ex.g_res.name_out() == ["g"]
    assert ex.d_res.name_in() == ["qd"] and ex.d_res.name_out() == ["d"]
    assert all(f.is_a("SXFunction") for f in ex.functions())
    assert (ex.nq, ex.nz) == (7, 10)
    assert export_residual(model, prefix="m1_").tau_res.name() == "m1_tau_res"


def test_values_match_torch(model: ContextualDeLaN) -> None:
    ex = export_residual(model)
    for q, qd, qdd, z in _points(5, 0):
        H, c, g = model.delan.terms(_t(q), _t(qd), _t(z))
        d = model.delan.dissipation(_t(qd))
        tau = model.delan(_t(q), _t(qd), _t(qdd), _t(z))
        d_ref = np.zeros(7) if d is None else d[0].numpy()
        np.testing.assert_allclose(np.array(ex.d_res(qd)).ravel(), d_ref, atol=1e-12, rtol=0)
        assert (d is None) or np.abs(d_ref).min() > 1e-3
        np.testing.assert_allclose(np.array(ex.H_res(q, z)), H[0].numpy(), atol=1e-9, rtol=0)
        np.testing.assert_allclose(
            np.array(ex.c_res(q, qd, z)).ravel(), c[0].numpy(), atol=1e-9, rtol=0
        )
        np.testing.assert_allclose(
            np.array(ex.g_res(q, z)).ravel(), g[0].numpy(), atol=1e-9, rtol=0
        )
        np.testing.assert_allclose(
            np.array(ex.tau_res(q, qd, qdd, z)).ravel(), tau[0].numpy(), atol=1e-9, rtol=0
        )
        assert np.abs(tau[0].numpy()).max() > 0.1


def test_jacobians_match_torch(model: ContextualDeLaN) -> None:
    ex = export_residual(model)
    syms = ex.tau_res.sx_in()
    tau = ex.tau_res(*syms)
    jac = ca.Function("tau_res_jacobians", syms, [ca.jacobian(tau, s) for s in syms])
    for q, qd, qdd, z in _points(3, 1):
        J_ca = [np.array(J) for J in jac(q, qd, qdd, z)]
        J_t = torch.autograd.functional.jacobian(
            lambda *a: model.delan(*(x[None] for x in a))[0],
            tuple(torch.from_numpy(x) for x in (q, qd, qdd, z)),
        )
        for a, b in zip(J_ca, J_t, strict=True):
            np.testing.assert_allclose(a, b.numpy(), atol=1e-6 * max(1.0, np.abs(a).max()), rtol=0)


def test_float32_model_exports_its_exact_weights() -> None:
    torch.manual_seed(3)
    m = ContextualDeLaN(ModelConfig(nq=3, nz=2, hidden=(8,), activation="softplus"))
    w = delan_weights(m)
    assert w.inertia.weights[0].dtype == np.float64 and w.inertia.weights[0].shape == (8, 8)
    ex = export_residual(w)
    q, qd, qdd, z = np.array([0.1, -0.3, 1.0]), np.ones(3), -np.ones(3), np.array([0.5, -1.0])
    ref = m.double().requires_grad_(False).delan(_t(q), _t(qd), _t(qdd), _t(z))[0].numpy()
    np.testing.assert_allclose(np.array(ex.tau_res(q, qd, qdd, z)).ravel(), ref, atol=1e-9, rtol=0)


def test_export_is_accepted_by_the_mpc_interface(model: ContextualDeLaN) -> None:
    residual = pytest.importorskip("cadelac.control.residual")
    fns = residual.ResidualFunctions.coerce(export_residual(model))
    assert (fns.nq, fns.nz) == (7, 10)


def test_export_generates_c(model: ContextualDeLaN, tmp_path) -> None:
    ex = export_residual(model)
    gen = ca.CodeGenerator("residual_delan.c")
    for f in ex.functions():
        gen.add(f)
    out = gen.generate(str(tmp_path) + "/")
    with open(out) as fh:
        text = fh.read()
    assert "tau_res" in text and "H_res" in text
