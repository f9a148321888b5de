"""The parametric export (weights as an input) reproduces the constant one and torch."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from cadelac.delan import DeLaNArchitecture, DeLaNWeights, ParametricResidualCasadi
from cadelac.dynamics import (
    ContextualDeLaN,
    ModelConfig,
    delan_weights,
    export_parametric_residual,
    export_residual,
)
from cadelac.errors import ConfigError


def _model(seed: int, cfg: ModelConfig | None = None) -> ContextualDeLaN:
    torch.manual_seed(seed)
    m = ContextualDeLaN(cfg or ModelConfig())
    g = torch.Generator().manual_seed(seed + 100)
    with torch.no_grad():
        for p in m.delan.parameters():
            p.add_(0.4 * torch.randn(p.shape, generator=g))
    m.delan.potential_scale.fill_(3.0 + seed)
    return m.double().requires_grad_(False)


@pytest.fixture(scope="module")
def models() -> tuple[ContextualDeLaN, ContextualDeLaN]:
    return _model(0), _model(1)


def _points(n: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    return [
        (rng.uniform(-2, 2, 7), rng.normal(size=7), rng.normal(size=7), rng.normal(size=10))
        for _ in range(n)
    ]


def test_flat_weights_round_trip_and_architecture(models) -> None:
    w0, w1 = (delan_weights(m) for m in models)
    arch = w0.architecture
    assert arch == w1.architecture and arch.key() == w1.architecture.key()
    assert arch.inertia.widths == (24, 30, 20, 28) and arch.potential.widths == (24, 30, 20, 1)
    theta = w0.flat()
    assert theta.shape == (arch.n_theta,) == (3350,)
    back = DeLaNWeights.from_flat(arch, theta)
    np.testing.assert_array_equal(back.flat(), theta)
    for a, b in zip(back.inertia.weights, w0.inertia.weights, strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.potential_scale == w0.potential_scale == 3.0
    other = delan_weights(_model(2, ModelConfig(hidden=(8,))))
    assert other.architecture != arch
    with pytest.raises(ConfigError):
        DeLaNWeights.from_flat(arch, theta[:-1])


def test_one_set_of_functions_serves_every_model_of_an_architecture(models) -> None:
    p0, p1 = (export_parametric_residual(m) for m in models)
    assert isinstance(p0, ParametricResidualCasadi) and p0.n_theta == 3350
    assert p0.tau_res is p1.tau_res  # cached per architecture
    assert p0.tau_res.serialize() == p1.tau_res.serialize()
    assert p0.theta is not None and p1.theta is not None
    assert not np.array_equal(p0.theta, p1.theta) and not p0.theta.flags.writeable
    assert p0.tau_res.name_in() == ["q", "qd", "qdd", "z", "theta"]
    assert p0.H_res.name_in() == ["q", "z", "theta"]
    assert all(f.is_a("SXFunction") for f in p0.functions())
    unbound = export_parametric_residual(p0.architecture)
    assert isinstance(unbound.architecture, DeLaNArchitecture) and unbound.theta is None
    assert export_residual(models[0], prefix="m1_").parametric().tau_res.name() == "m1_tau_res"
    with pytest.raises(ConfigError):
        p0.bind(delan_weights(_model(3, ModelConfig(hidden=(8,)))))


def test_values_and_jacobians_match_the_constant_export_and_torch(models) -> None:
    for m in models:
        const = export_residual(m)
        par = export_parametric_residual(m)
        th = par.theta
        assert th is not None
        syms = const.tau_res.sx_in()
        jac_c = ca.Function("jc", syms, [ca.jacobian(const.tau_res(*syms), s) for s in syms])
        tau_p = par.tau_res(*syms, ca.DM(th))
        jac_p = ca.Function("jp", syms, [ca.jacobian(tau_p, s) for s in syms])
        for q, qd, qdd, z in _points(4, 0):
            for name in ("H_res", "c_res", "g_res", "tau_res"):
                fc, fp = getattr(const, name), getattr(par, name)
                args = {"q": q, "qd": qd, "qdd": qdd, "z": z}
                xs = [args[n] for n in fc.name_in()]
                np.testing.assert_allclose(
                    np.array(fp(*xs, th)), np.array(fc(*xs)), atol=1e-10, rtol=0
                )
            tau_t = m.delan(*(torch.from_numpy(x)[None] for x in (q, qd, qdd, z)))[0].numpy()
            np.testing.assert_allclose(
                np.array(par.tau_res(q, qd, qdd, z, th)).ravel(), tau_t, atol=1e-9, rtol=0
            )
            for jp, jc in zip(jac_p(q, qd, qdd, z), jac_c(q, qd, qdd, z), strict=True):
                a, b = np.array(jp), np.array(jc)
                np.testing.assert_allclose(a, b, atol=1e-9 * max(1.0, np.abs(b).max()), rtol=0)
            J_t = torch.autograd.functional.jacobian(
                lambda *x, m=m: m.delan(*(v[None] for v in x))[0],
                tuple(torch.from_numpy(x) for x in (q, qd, qdd, z)),
            )
            for jp, jt in zip(jac_p(q, qd, qdd, z), J_t, strict=True):
                a = np.array(jp)
                np.testing.assert_allclose(a, jt.numpy(), atol=1e-9 * max(1.0, np.abs(a).max()))


def test_bind_swaps_the_weights_without_rebuilding(models) -> None:
    p0, p1 = (export_parametric_residual(m) for m in models)
    swapped = p0.bind(delan_weights(models[1]))
    assert swapped.tau_res is p0.tau_res
    assert swapped.theta is not None and p1.theta is not None
    np.testing.assert_array_equal(swapped.theta, p1.theta)
    q, qd, qdd, z = _points(1, 5)[0]
    ref = np.array(export_residual(models[1]).tau_res(q, qd, qdd, z))
    assert swapped.theta is not None
    np.testing.assert_allclose(
        np.array(swapped.tau_res(q, qd, qdd, z, swapped.theta)), ref, atol=1e-10, rtol=0
    )
    np.testing.assert_array_equal(p0.bind(p1.theta).theta, p1.theta)  # a flat vector too


def test_parametric_export_generates_c(models, tmp_path) -> None:
    par = export_parametric_residual(models[0])
    gen = ca.CodeGenerator("residual_delan_param.c")
    for f in par.functions():
        gen.add(f)
    with open(gen.generate(str(tmp_path) + "/")) as fh:
        text = fh.read()
    assert "tau_res" in text and "H_res" in text
