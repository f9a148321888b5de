"""The wrench EKF identifies a static offset payload's gravity wrench (force *and* moment).

Plant: the nominal arm with a 2 kg point mass 0.1 m off the hand's axis (RK4 at 1 kHz), held
at the home pose by EKF-MPC. The true wrench at the EE origin, world-aligned, is
``F = m g`` and ``M = (R_ee c) x m g``. The paper's force-only filter cannot represent ``M``
(it is what drives joint 7); the wrench filter converges to both.
"""

from __future__ import annotations

import numpy as np
from mpc_test_support import plant_step

from cadelac.control import BuildOptions, EKFMPCController, MPCSettings, ekf_mpc
from cadelac.control.settings import EKFSettings
from cadelac.robot import NominalModel, Payload, get_robot

GRAVITY = np.array([0.0, 0.0, -9.81])


def _hold(settings: EKFSettings, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nominal = NominalModel(get_robot("panda"))
    payload = Payload(2.0, (0.1, 0.0, 0.05))
    plant = nominal.with_payload(payload)
    ctrl = ekf_mpc(nominal, MPCSettings(build=BuildOptions(compile=False)), settings)
    assert isinstance(ctrl, EKFMPCController)
    q0 = nominal.spec.q_home.copy()
    q, qd = q0.copy(), np.zeros(7)
    q_ref, qd_ref = np.tile(q0, (13, 1)), np.zeros((13, 7))
    ctrl.reset(q, qd)
    history = []
    for _ in range(steps):
        out = ctrl.step(q, qd, q_ref, qd_ref)
        assert ctrl.estimate is not None
        history.append(np.r_[ctrl.estimate.force, ctrl.estimate.moment])
        q, qd = plant_step(plant, q, qd, out.tau)
    R = nominal.ee_pose(q).rotation
    force = payload.mass * GRAVITY
    moment = np.cross(R @ payload.com_array, force)
    return np.asarray(history), force, moment


def test_wrench_ekf_converges_to_the_gravity_wrench_within_one_second() -> None:
    """With the paper's noise levels: within 5 % after 1 s and 1 % after 2 s."""
    history, force, moment = _hold(EKFSettings(wrench=True), steps=100)  # 2 s at 50 Hz
    for k, tol in ((50, 0.05), (99, 0.01)):  # after 1 s and 2 s
        np.testing.assert_allclose(history[k, :3], force, atol=tol * np.linalg.norm(force))
        np.testing.assert_allclose(history[k, 3:], moment, atol=tol * np.linalg.norm(moment))


def test_force_only_filter_leaves_the_moment_unexplained() -> None:
    history, _, moment = _hold(EKFSettings(), steps=100)
    assert np.all(history[:, 3:] == 0.0)  # no moment in its state
    assert np.linalg.norm(moment) > 0.5  # [N·m], what it misses
