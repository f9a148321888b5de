"""The EKF converges to a constant EE force applied in simulation (nominal + J^T F)."""

from __future__ import annotations

import numpy as np
from mpc_test_support import plant_step

from cadelac.control import BuildOptions, EKFMPCController, MPCSettings, ekf_mpc
from cadelac.robot import NominalModel, get_robot


def test_ekf_mpc_estimates_a_constant_ee_force() -> None:
    nominal = NominalModel(get_robot("panda"))
    ctrl = ekf_mpc(settings=MPCSettings(build=BuildOptions(compile=False)), nominal=nominal)
    assert isinstance(ctrl, EKFMPCController)
    force = np.array([5.0, -8.0, -20.0])  # [N], e.g. a 2 kg load plus a push
    q0 = nominal.spec.q_home.copy()
    q, qd = q0.copy(), np.zeros(7)
    q_ref, qd_ref = np.tile(q0, (13, 1)), np.zeros((13, 7))
    ctrl.reset(q, qd)
    estimates = []
    for _ in range(80):
        out = ctrl.step(q, qd, q_ref, qd_ref)
        assert ctrl.estimate is not None and out.tau_ext is not None
        estimates.append(ctrl.estimate.force)
        np.testing.assert_allclose(out.tau_ext, nominal.ee_jacobian(q)[:3].T @ estimates[-1])
        q, qd = plant_step(nominal, q, qd, out.tau, force=force)
    est = np.asarray(estimates)
    np.testing.assert_allclose(est[-10:].mean(axis=0), force, atol=1.0)
    # With the force compensated the MPC returns to the reference (slowly: with the paper's
    # Q the velocity penalty is 1/10 of the position one, a ~0.7 s time constant).
    assert np.abs(q - q0).max() < 1e-2
