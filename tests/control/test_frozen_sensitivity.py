"""CaDeLaC with the residual Jacobian frozen (per interval, per stride, once per step) acts
like exact sensitivities."""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.control import BuildOptions, MPCController, MPCSettings, cadelac_mpc
from cadelac.control.residual import random_delan_residual
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, get_robot


def test_frozen_and_exact_residual_sensitivities_give_the_same_torques() -> None:
    nominal = NominalModel(get_robot("panda"))
    residual = random_delan_residual(seed=2)
    vm = BuildOptions(compile=False)
    modes: dict[str, MPCSettings] = {
        "exact": MPCSettings(build=vm, residual_sensitivity="exact"),
        "frozen": MPCSettings(build=vm, residual_jacobian_stride=1),
        "stride3": MPCSettings(build=vm, residual_jacobian_stride=3),
        "once": MPCSettings(build=vm),  # the default: once per step
    }
    ctrls = {
        name: cadelac_mpc(settings=s, nominal=nominal, residual=residual)
        for name, s in modes.items()
    }
    exact = ctrls["exact"]
    assert isinstance(exact, MPCController)
    z = np.random.default_rng(0).normal(size=10)
    q0 = nominal.spec.q_home.copy()
    amp = np.array([0.3, 0.2, 0.3, 0.3, 0.5, 0.3, 0.5])
    taus = {}
    for name, c in ctrls.items():
        q, qd = q0.copy(), np.zeros(7)
        c.reset(q, qd)
        out_taus = []
        for k in range(5):
            t = (k + np.arange(13))[:, None] * 0.02
            q_ref, qd_ref = q0 + amp * (1 - np.cos(np.pi * t)), amp * np.pi * np.sin(np.pi * t)
            out = c.step(q, qd, q_ref, qd_ref, z=z)
            assert out.status == "ok"
            out_taus.append(out.tau)
            # plant: the exact model itself
            x = exact.simulate_interval(np.r_[qd, q], out.tau, exact.model.parameters(z=z))[0]
            qd, q = x[:7], x[7:]
        taus[name] = np.asarray(out_taus)
    for name in ("frozen", "stride3", "once"):
        np.testing.assert_allclose(taus[name], taus["exact"], atol=2e-2)
    # ... and the approximations differ from each other (the stride is really applied)
    assert np.abs(taus["once"] - taus["frozen"]).max() > 1e-7


def test_jacobian_stride_validation_and_resolution() -> None:
    assert MPCSettings().jacobian_stride == 12
    assert MPCSettings(residual_jacobian_stride=5).jacobian_stride == 5
    assert MPCSettings(horizon=4, residual_jacobian_stride=5).jacobian_stride == 4
    for bad in (0, -1, 1.5):
        with pytest.raises(ConfigError, match="residual_jacobian_stride"):
            MPCSettings(residual_jacobian_stride=bad)  # type: ignore[arg-type]
