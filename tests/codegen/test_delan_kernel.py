"""The hand-written C kernels of the residual DeLaN against its CasADi expression (values and
the exact Jacobian), and the rendering of their template."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from cadelac.codegen import BuildOptions
from cadelac.codegen.delan_kernel import kernel_source, load_kernel
from cadelac.delan import ParametricResidualCasadi, tril_layout
from cadelac.dynamics import ContextualDeLaN, ModelConfig, export_parametric_residual
from cadelac.errors import ConfigError

CONFIGS = {
    "paper": ModelConfig(),
    "softplus-3-layers": ModelConfig(nz=3, hidden=(8, 6, 5), activation="softplus"),
    "one-hidden": ModelConfig(nz=2, hidden=(9,)),
    "friction": ModelConfig(nz=3, hidden=(8, 6), friction="viscous_coulomb"),
}


def _export(cfg: ModelConfig, seed: int = 0) -> ParametricResidualCasadi:
    torch.manual_seed(seed)
    return export_parametric_residual(ContextualDeLaN(cfg))


@pytest.fixture(scope="module")
def build(tmp_path_factory: pytest.TempPathFactory) -> BuildOptions:
    return BuildOptions(flags=("-O1",), cache_dir=tmp_path_factory.mktemp("kernel_cache"))


def test_the_kernel_places_L_by_the_one_layout() -> None:
    arch = _export(CONFIGS["paper"]).architecture
    rows, cols = tril_layout(arch.nq)
    source = kernel_source(arch)
    assert f"static const int TR[28] = {{{', '.join(map(str, rows))}}};" in source
    assert f"static const int TC[28] = {{{', '.join(map(str, cols))}}};" in source
    assert "${" not in source  # every template field filled


@pytest.mark.parametrize("name", list(CONFIGS))
def test_kernels_match_the_casadi_export(name: str, build: BuildOptions) -> None:
    cfg = CONFIGS[name]
    ex = _export(cfg)
    kernels, _ = load_kernel(ex.architecture, build)
    nq, nz = cfg.nq, cfg.nz
    q, qd, a = (ca.SX.sym(n, nq) for n in ("q", "qd", "a"))
    z, th = ca.SX.sym("z", nz), ca.SX.sym("theta", ex.n_theta)
    jac_ref = ca.Function(
        "J", [q, qd, a, z, th], [ca.jacobian(ex.tau_res(q, qd, a, z, th), ca.vertcat(q, qd))]
    )
    rng = np.random.default_rng(1)
    assert ex.theta is not None
    theta = ex.theta + 0.3 * rng.normal(size=ex.theta.size)  # away from the initialisation
    for _ in range(4):
        qv, qdv, av, zv = (
            rng.normal(size=nq),
            2 * rng.normal(size=nq),
            3 * rng.normal(size=nq),
            rng.normal(size=nz),
        )
        H, n = (np.array(v) for v in kernels.terms(qv, qdv, zv, theta))
        H_ref = np.array(ex.H_res(qv, zv, theta))
        n_ref = np.array(
            ex.c_res(qv, qdv, zv, theta) + ex.g_res(qv, zv, theta) + ex.d_res(qdv, theta)
        )
        np.testing.assert_allclose(H, H_ref, atol=1e-12 * max(1.0, np.abs(H_ref).max()))
        np.testing.assert_allclose(n, n_ref, atol=1e-12 * max(1.0, np.abs(n_ref).max()))
        J = np.array(kernels.jacobian(qv, qdv, av, zv, theta))
        J_ref = np.array(jac_ref(qv, qdv, av, zv, theta))
        assert J.shape == (nq, 2 * nq)
        np.testing.assert_allclose(J, J_ref, atol=1e-11 * max(1.0, np.abs(J_ref).max()))


@pytest.mark.parametrize("name", ["paper", "friction"])
def test_kernel_jacobian_against_finite_differences(name: str, build: BuildOptions) -> None:
    ex = _export(CONFIGS[name], seed=3)
    kernels, _ = load_kernel(ex.architecture, build)
    rng = np.random.default_rng(2)
    nz = CONFIGS[name].nz
    q, qd, a, z = rng.normal(size=7), rng.normal(size=7), rng.normal(size=7), rng.normal(size=nz)

    def tau(x: np.ndarray) -> np.ndarray:
        H, n = kernels.terms(x[:7], x[7:], z, ex.theta)
        return np.array(H) @ a + np.array(n).ravel()

    x0, h = np.r_[q, qd], 1e-6
    fd = np.column_stack([(tau(x0 + h * e) - tau(x0 - h * e)) / (2 * h) for e in np.eye(14)])
    J = np.array(kernels.jacobian(q, qd, a, z, ex.theta))
    np.testing.assert_allclose(J, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))


def test_unsupported_architecture_is_refused() -> None:
    arch = _export(ModelConfig(activation="tanh")).architecture
    bad = type(arch)(
        arch.nq, arch.nz, arch.eps, type(arch.inertia)(arch.inertia.widths, "relu"), arch.potential
    )
    with pytest.raises(ConfigError, match="tanh/softplus"):
        kernel_source(bad)
