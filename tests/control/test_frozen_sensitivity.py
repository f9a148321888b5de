"""CaDeLaC with the residual Jacobian frozen per interval acts like exact sensitivities."""

from __future__ import annotations

import numpy as np

from cadelac.control import BuildOptions, MPCController, MPCSettings, make_controller
from cadelac.control.residual import random_delan_residual
from cadelac.robot import NominalModel, get_robot


def test_frozen_and_exact_residual_sensitivities_give_the_same_torques() -> None:
    nominal = NominalModel(get_robot("panda"))
    residual = random_delan_residual(seed=2)
    ctrls = {
        sens: make_controller(
            "cadelac",
            settings=MPCSettings(build=BuildOptions(compile=False), residual_sensitivity=sens),
            nominal=nominal,
            residual=residual,
        )
        for sens in ("exact", "frozen")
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
    np.testing.assert_allclose(taus["frozen"], taus["exact"], atol=2e-2)
