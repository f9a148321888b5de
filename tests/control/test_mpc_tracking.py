"""Closed loop: the nominal MPC tracks a reference on the unloaded arm (plant = Pinocchio ABA,
RK4 at 1 ms, zero-order hold of the 50 Hz torque)."""

from __future__ import annotations

import numpy as np
import pytest
from mpc_test_support import plant_step, sine_reference

from cadelac.control import BuildOptions, MPCSettings, nominal_mpc
from cadelac.robot import NominalModel, get_robot

VM = BuildOptions(compile=False)
AMPLITUDE = np.array([0.5, 0.3, 0.5, 0.4, 0.8, 0.5, 0.8])


def _rollout(torque_cost: str, steps: int = 75) -> tuple[np.ndarray, list[str], float]:
    nominal = NominalModel(get_robot("panda"))
    ctrl = nominal_mpc(settings=MPCSettings(build=VM, torque_cost=torque_cost), nominal=nominal)
    q0 = nominal.spec.q_home.copy()
    q, qd = q0.copy(), np.zeros(7)
    ctrl.reset(q, qd)
    errors, statuses, tau_max = [], [], 0.0
    limit = nominal.spec.tau_limit
    for k in range(steps):
        q_ref, qd_ref = sine_reference(q0, (k + np.arange(13)) * 0.02, AMPLITUDE)
        out = ctrl.step(q, qd, q_ref, qd_ref)
        assert np.all(np.abs(out.tau) <= limit + 1e-12)
        assert out.t_model > 0 and out.t_qp > 0 and out.t_total >= out.t_model + out.t_qp
        errors.append(q - q_ref[0])
        statuses.append(out.status)
        tau_max = max(tau_max, float(np.max(np.abs(out.tau) / limit)))
        q, qd = plant_step(nominal, q, qd, out.tau)
    return np.asarray(errors), statuses, tau_max


@pytest.fixture(scope="module")
def feedforward_run() -> tuple[np.ndarray, list[str], float]:
    return _rollout("feedforward")


def test_nominal_mpc_tracks_on_the_unloaded_arm(feedforward_run) -> None:
    errors, statuses, _ = feedforward_run
    assert set(statuses) == {"ok"}
    rmse = np.sqrt(np.mean(errors**2, axis=0))
    assert np.all(rmse < 5e-3), rmse  # measured ~5e-4 rad
    assert np.abs(errors).max() < 1e-2


def test_feedforward_torque_cost_tracks_better_than_absolute(feedforward_run) -> None:
    """The paper's ||u||_R taken literally costs R g(q)² per stage for holding the arm, a
    bias the optimiser trades against tracking error; penalising u - ID(ref) does not."""
    errors_ff, _, _ = feedforward_run
    errors_abs, statuses, _ = _rollout("absolute")
    assert set(statuses) == {"ok"}
    rmse_ff = np.sqrt(np.mean(errors_ff**2))
    rmse_abs = np.sqrt(np.mean(errors_abs**2))
    assert rmse_ff < 0.25 * rmse_abs, (rmse_ff, rmse_abs)
