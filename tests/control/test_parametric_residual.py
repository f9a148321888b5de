"""The residual's weights as a runtime input: same numbers as constant weights, one compiled
library per architecture, and concurrent builders that do not both compile."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from cadelac.control import BuildOptions, MPCController, MPCSettings, cadelac_mpc
from cadelac.control.arm_ode import ArmODE
from cadelac.control.residual import ResidualFunctions
from cadelac.control.settings import ResidualSensitivity, ResidualWeights
from cadelac.dynamics import (
    ContextualDeLaN,
    ModelConfig,
    export_parametric_residual,
    export_residual,
)
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, get_robot

VM = BuildOptions(compile=False)
WEIGHT_FORMS: tuple[ResidualWeights, ...] = ("parameter", "constant")


def _model(seed: int, cfg: ModelConfig | None = None) -> ContextualDeLaN:
    torch.manual_seed(seed)
    m = ContextualDeLaN(cfg or ModelConfig())
    with torch.no_grad():  # a residual of a few N·m, like a trained one
        m.delan.inertia_net.linears[-1].weight.mul_(0.3)
        m.delan.inertia_net.linears[-1].bias[: m.delan.nq].sub_(3.0)
    m.delan.potential_scale.fill_(2.0)
    return m


@pytest.fixture(scope="module")
def nominal() -> NominalModel:
    return NominalModel(get_robot("panda"))


def test_coerce_picks_the_form_and_the_fingerprint_ignores_the_weights() -> None:
    a, b = export_residual(_model(0)), export_residual(_model(1))
    pa, pb = ResidualFunctions.coerce(a), ResidualFunctions.coerce(b)
    assert pa.parametric and pa.n_theta == 3350 and pa.theta is not None
    assert pa.fingerprint() == pb.fingerprint()
    ca_, cb = ResidualFunctions.coerce(a, "constant"), ResidualFunctions.coerce(b, "constant")
    assert not ca_.parametric and ca_.n_theta == 0
    assert ca_.fingerprint() != cb.fingerprint() != pa.fingerprint()
    assert ResidualFunctions.coerce(a.parametric()).parametric
    bound = pa.constant()  # theta substituted back
    rng = np.random.default_rng(0)
    q, qd, qdd, z = (rng.normal(size=n) for n in (7, 7, 7, 10))
    np.testing.assert_allclose(
        np.array(bound.tau(q, qd, qdd, z)), np.array(a.tau_res(q, qd, qdd, z)), atol=1e-12
    )
    with pytest.raises(ConfigError):
        ResidualFunctions.coerce(a, "sometimes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):  # an unbound parametric export
        ResidualFunctions.coerce(export_parametric_residual(a.weights.architecture))
    with pytest.raises(ConfigError):
        MPCSettings(residual_weights="baked")  # type: ignore[arg-type]


def test_ode_functions_match_the_constant_form(nominal: NominalModel) -> None:
    ex = export_residual(_model(0))
    odes = {w: ArmODE(nominal, ResidualFunctions.coerce(ex, w)) for w in WEIGHT_FORMS}
    par, const = odes["parameter"], odes["constant"]
    assert par.n_theta == 3350 and const.n_theta == 0
    fp, fc = par.build(), const.build()
    theta = ResidualFunctions.coerce(ex).theta
    rng = np.random.default_rng(1)
    for _ in range(3):
        q, qd, u = (
            nominal.spec.q_home + 0.3 * rng.normal(size=7),
            rng.normal(size=7),
            rng.normal(scale=5, size=7),
        )
        p = par.layout.pack(z=rng.normal(size=10))
        for name, args in (
            ("ode_jacobian", (q, qd, u, p)),
            ("inverse_dynamics", (q, qd, u, p)),
            ("residual_jacobian", (q, qd, u, p)),
            ("ode_frozen", (q, qd, u, p, rng.normal(size=(7, 14)))),
        ):
            a = getattr(fp, name).call([*args, theta])
            b = getattr(fc, name).call(list(args))
            for x, y in zip(a, b, strict=True):
                x, y = np.array(x), np.array(y)
                np.testing.assert_allclose(x, y, atol=1e-9 * max(1.0, np.abs(y).max()), rtol=0)


@pytest.mark.parametrize("sensitivity", ["frozen", "exact"])
def test_parametric_and_constant_controllers_give_the_same_torques(
    nominal: NominalModel, sensitivity: ResidualSensitivity
) -> None:
    ex = export_residual(_model(2))
    ctrls = {
        w: cadelac_mpc(
            settings=MPCSettings(
                build=VM,
                residual_sensitivity=sensitivity,
                residual_weights=w,  # type: ignore[arg-type]
            ),
            nominal=nominal,
            residual=ex,
        )
        for w in WEIGHT_FORMS
    }
    z = np.random.default_rng(3).normal(size=10)
    q0 = nominal.spec.q_home.copy()
    taus = {}
    for w, c in ctrls.items():
        assert isinstance(c, MPCController)
        assert c.model.ode.residual is not None
        assert c.model.ode.residual.parametric == (w == "parameter")
        q, qd = q0.copy(), np.zeros(7)
        c.reset(q, qd)
        out = []
        for k in range(4):
            t = (k + np.arange(13))[:, None] * 0.02
            q_ref, qd_ref = (
                q0 + 0.2 * (1 - np.cos(np.pi * t)),
                0.2 * np.pi * np.sin(np.pi * t) * np.ones(7),
            )
            r = c.step(q, qd, q_ref, qd_ref, z=z)
            assert r.status == "ok"
            out.append(r.tau)
            x = c.simulate_interval(np.r_[qd, q], r.tau)[0]
            qd, q = x[:7], x[7:]
        taus[w] = np.asarray(out)
    np.testing.assert_allclose(taus["parameter"], taus["constant"], atol=1e-8, rtol=0)


def test_a_retrained_model_of_the_same_architecture_hits_the_cache(
    nominal: NominalModel, tmp_path: Path
) -> None:
    cfg = ModelConfig(nz=3, hidden=(6,))  # small: cheap to compile
    settings = MPCSettings(build=BuildOptions(flags=("-O0",), cache_dir=tmp_path))
    first = cadelac_mpc(
        settings=settings, nominal=nominal, residual=export_residual(_model(4, cfg))
    )
    assert isinstance(first, MPCController) and not first.build_info.cached
    other = export_residual(_model(5, cfg))
    t0 = time.perf_counter()
    second = cadelac_mpc(settings=settings, nominal=nominal, residual=other)
    assert isinstance(second, MPCController)
    assert second.build_info.cached and time.perf_counter() - t0 < 2.0
    assert second.build_info.path == first.build_info.path
    assert len(list(tmp_path.glob("mpc_*.so"))) == 1  # (plus the DeLaN kernel library)
    # The cached library evaluates the *new* weights: same torques as the VM on them.
    vm = cadelac_mpc(settings=MPCSettings(build=VM), nominal=nominal, residual=other)
    z = np.array([0.5, -1.0, 0.2])
    q0 = nominal.spec.q_home.copy()
    t = np.arange(13)[:, None] * 0.02
    q_ref, qd_ref = q0 + 0.2 * np.sin(3 * t), 0.6 * np.cos(3 * t) * np.ones(7)
    taus = {}
    for name, c in (("first", first), ("second", second), ("vm", vm)):
        c.reset(q0, np.zeros(7))
        taus[name] = [c.step(q0, np.zeros(7), q_ref, qd_ref, z=z).tau for _ in range(2)]
    np.testing.assert_allclose(taus["second"], taus["vm"], atol=1e-8)
    assert np.abs(np.asarray(taus["first"]) - np.asarray(taus["vm"])).max() > 1e-3
    # The constant form still keys on the weights.
    const = MPCSettings(build=settings.build, residual_weights="constant")
    c1 = cadelac_mpc(settings=const, nominal=nominal, residual=other)
    assert isinstance(c1, MPCController) and not c1.build_info.cached
    assert c1.build_info.path != first.build_info.path


_WORKER = """
import json, sys, time
import casadi as ca
from cadelac.codegen.build import BuildOptions, load_or_build

def build():
    time.sleep(1.5)  # a slow build widens the race window
    x = ca.SX.sym("x", 3)
    return [ca.Function("twice", [x], [2 * x])]

opts = BuildOptions(flags=("-O0",), cache_dir=sys.argv[1])
fs, info = load_or_build("race", ["k"], ["twice"], build, opts)
print(json.dumps({"cached": info.cached, "wait": info.wait_s, "v": float(fs["twice"](1.0)[0])}))
"""


def test_concurrent_builders_compile_once(tmp_path: Path) -> None:
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WORKER, str(tmp_path)], stdout=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    outs = [json.loads(p.communicate(timeout=120)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sorted(o["cached"] for o in outs) == [False, True]  # one compiled, one waited
    waiter = next(o for o in outs if o["cached"])
    assert waiter["wait"] > 0.5
    assert all(o["v"] == 2.0 for o in outs)
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".so"] != []
    assert not list(tmp_path.glob(".*.tmp*"))
