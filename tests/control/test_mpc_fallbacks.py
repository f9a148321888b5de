"""Robustness: injected solver failures fall back (shifted plan, then gravity + PD)."""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.control import BuildOptions, MPCController, MPCSettings, nominal_mpc
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, get_robot


@pytest.fixture(scope="module")
def nominal() -> NominalModel:
    return NominalModel(get_robot("panda"))


def _ctrl(nominal: NominalModel) -> MPCController:
    ctrl = nominal_mpc(settings=MPCSettings(build=BuildOptions(compile=False)), nominal=nominal)
    assert isinstance(ctrl, MPCController)
    return ctrl


def _hold(nominal: NominalModel) -> tuple[np.ndarray, np.ndarray]:
    q0 = nominal.spec.q_home
    return np.tile(q0, (13, 1)), np.zeros((13, 7))


def test_status_failure_uses_the_shifted_plan_then_pd(nominal: NominalModel) -> None:
    ctrl = _ctrl(nominal)
    q0 = nominal.spec.q_home.copy()
    q_ref, qd_ref = _hold(nominal)
    ctrl.reset(q0, np.zeros(7))
    first = ctrl.step(q0, np.zeros(7), q_ref, qd_ref)
    assert first.status == "ok" and first.fallbacks == 0
    ctrl.inject_failure(count=ctrl.N + 1)
    statuses = []
    for k in range(ctrl.N + 1):
        out = ctrl.step(q0, np.zeros(7), q_ref, qd_ref)
        statuses.append(out.status)
        if k == 0:  # the previous plan's input for this step
            np.testing.assert_allclose(out.tau, first.u_pred[1])
        assert not out.qp_success
        assert np.all(np.abs(out.tau) <= nominal.spec.tau_limit)
    assert statuses[: ctrl.N - 1] == ["fallback_shift"] * (ctrl.N - 1)
    assert statuses[-1] == "fallback_pd"
    assert out.fallbacks == ctrl.N + 1
    # At rest on the reference the PD fallback is pure gravity compensation.
    np.testing.assert_allclose(out.tau, nominal.gravity(q0), atol=1e-9)
    # ... and the controller recovers.
    assert ctrl.step(q0, np.zeros(7), q_ref, qd_ref).status == "ok"


def test_nan_solution_without_a_plan_gives_clamped_pd(nominal: NominalModel) -> None:
    ctrl = _ctrl(nominal)
    q = nominal.spec.q_home + 0.5
    q_ref, qd_ref = _hold(nominal)
    ctrl.reset(q, np.zeros(7))
    ctrl.inject_failure(kind="nan")
    out = ctrl.step(q, np.full(7, -30.0), q_ref, qd_ref)
    assert out.status == "fallback_pd" and not out.qp_success
    assert np.all(np.abs(out.tau) <= nominal.spec.tau_limit)
    assert np.any(np.abs(out.tau) == nominal.spec.tau_limit)  # the big PD demand is clamped


def test_bad_inputs_are_rejected(nominal: NominalModel) -> None:
    ctrl = _ctrl(nominal)
    q_ref, qd_ref = _hold(nominal)
    with pytest.raises(ConfigError):
        ctrl.step(np.zeros(7), np.zeros(7), q_ref[:5], qd_ref)
    with pytest.raises(ConfigError):
        ctrl.step(np.full(7, np.nan), np.zeros(7), q_ref, qd_ref)
    with pytest.raises(ConfigError):
        ctrl.step(np.zeros(7), np.zeros(7), q_ref, qd_ref, z=np.zeros(10))
    with pytest.raises(ConfigError):
        ctrl.inject_failure(kind="boom")  # type: ignore[arg-type]
