"""The hand-written C kernels of the residual DeLaN against the CasADi export (values and
the exact Jacobian), and the compiled MPC that uses them against the SX model."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch

from cadelac.control import BuildOptions, MPCController, MPCSettings, cadelac_mpc
from cadelac.control.delan_kernel import _tril_layout, kernel_source, load_kernel
from cadelac.dynamics import ContextualDeLaN, ModelConfig
from cadelac.dynamics.casadi_export import (
    ParametricResidualCasadi,
    export_parametric_residual,
    export_residual,
)
from cadelac.dynamics.delan import tril_layout
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, get_robot

CONFIGS = {
    "paper": ModelConfig(),
    "softplus-3-layers": ModelConfig(nz=3, hidden=(8, 6, 5), activation="softplus"),
    "one-hidden": ModelConfig(nz=2, hidden=(9,)),
}


def _export(cfg: ModelConfig, seed: int = 0) -> ParametricResidualCasadi:
    torch.manual_seed(seed)
    return export_parametric_residual(ContextualDeLaN(cfg))


@pytest.fixture(scope="module")
def build(tmp_path_factory: pytest.TempPathFactory) -> BuildOptions:
    return BuildOptions(flags=("-O1",), cache_dir=tmp_path_factory.mktemp("kernel_cache"))


def test_tril_layout_matches_the_torch_model() -> None:
    for n in (1, 2, 7):
        rows, cols = tril_layout(n)
        assert _tril_layout(n) == (rows.tolist(), cols.tolist())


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
        n_ref = np.array(ex.c_res(qv, qdv, zv, theta) + ex.g_res(qv, zv, theta))
        np.testing.assert_allclose(H, H_ref, atol=1e-12 * max(1.0, np.abs(H_ref).max()))
        np.testing.assert_allclose(n, n_ref, atol=1e-12 * max(1.0, np.abs(n_ref).max()))
        J = np.array(kernels.jacobian(qv, qdv, av, zv, theta))
        J_ref = np.array(jac_ref(qv, qdv, av, zv, theta))
        assert J.shape == (nq, 2 * nq)
        np.testing.assert_allclose(J, J_ref, atol=1e-11 * max(1.0, np.abs(J_ref).max()))


def test_kernel_jacobian_against_finite_differences(build: BuildOptions) -> None:
    ex = _export(CONFIGS["paper"], seed=3)
    kernels, _ = load_kernel(ex.architecture, build)
    rng = np.random.default_rng(2)
    q, qd, a, z = rng.normal(size=7), rng.normal(size=7), rng.normal(size=7), rng.normal(size=10)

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


@pytest.mark.parametrize(
    ("weights", "projection"),
    [("parameter", "none"), ("constant", "none"), ("parameter", "flange")],
)
def test_compiled_mpc_with_the_kernels_matches_the_sx_model(
    weights: str, projection: str, build: BuildOptions, tmp_path: Path
) -> None:
    """The kernel path (compiled) and the SX path (CasADi's VM) give the same torques."""
    nominal = NominalModel(get_robot("panda"))
    torch.manual_seed(4)
    res = export_residual(ContextualDeLaN(ModelConfig()))
    z = np.random.default_rng(0).normal(size=10)
    ctrls = {
        kind: cadelac_mpc(
            settings=MPCSettings(
                build=opts,
                residual_weights=weights,  # type: ignore[arg-type]
                residual_projection=projection,  # type: ignore[arg-type]
            ),
            nominal=nominal,
            residual=res,
        )
        for kind, opts in (("kernel", build), ("sx", BuildOptions(compile=False)))
    }
    sx = ctrls["sx"]
    assert isinstance(sx, MPCController)
    q0 = nominal.spec.q_home.copy()
    amp = np.array([0.3, 0.2, 0.3, 0.3, 0.5, 0.3, 0.5])
    taus = {}
    for kind, c in ctrls.items():
        assert isinstance(c, MPCController)
        q, qd = q0.copy(), np.zeros(7)
        c.reset(q, qd)
        out = []
        for k in range(4):
            t = (k + np.arange(13))[:, None] * 0.02
            r = c.step(
                q, qd, q0 + amp * (1 - np.cos(np.pi * t)), amp * np.pi * np.sin(np.pi * t), z=z
            )
            assert r.status == "ok"
            out.append(r.tau)
            x = sx.simulate_interval(np.r_[qd, q], r.tau, sx.model.parameters(z=z))[0]
            qd, q = x[:7], x[7:]
        taus[kind] = np.array(out)
    np.testing.assert_allclose(taus["kernel"], taus["sx"], atol=1e-9 * np.abs(taus["sx"]).max())
