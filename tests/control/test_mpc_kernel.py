"""The compiled MPC with the residual DeLaN's C kernels against the same MPC evaluated from
the SX model in CasADi's virtual machine."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cadelac.control import BuildOptions, MPCController, MPCSettings, cadelac_mpc
from cadelac.dynamics import ContextualDeLaN, ModelConfig, export_residual
from cadelac.robot import NominalModel, get_robot


@pytest.fixture(scope="module")
def build(tmp_path_factory: pytest.TempPathFactory) -> BuildOptions:
    return BuildOptions(flags=("-O1",), cache_dir=tmp_path_factory.mktemp("kernel_cache"))


@pytest.mark.parametrize(
    ("weights", "projection", "friction"),
    [
        ("parameter", "none", "none"),
        ("constant", "none", "none"),
        ("parameter", "flange", "none"),
        ("parameter", "none", "viscous_coulomb"),
    ],
)
def test_compiled_mpc_with_the_kernels_matches_the_sx_model(
    weights: str, projection: str, friction: str, build: BuildOptions, tmp_path: Path
) -> None:
    """The kernel path (compiled) and the SX path (CasADi's VM) give the same torques, with
    and without the residual's friction term."""
    nominal = NominalModel(get_robot("panda"))
    torch.manual_seed(4)
    model = ContextualDeLaN(ModelConfig(friction=friction))
    if model.delan.friction_coulomb_raw is not None:
        with torch.no_grad():  # softplus(0.5) = 0.97 N·m, about the FR3 Coulomb friction
            model.delan.friction_coulomb_raw.fill_(0.5)
    res = export_residual(model)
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
