"""One builder per controller; CaDeLaC with a zero residual and the oracle with no payload
act exactly like the nominal MPC."""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.control import (
    BuildOptions,
    EKFMPCController,
    MPCController,
    MPCSettings,
    cadelac_mpc,
    ekf_mpc,
    nominal_mpc,
    oracle_mpc,
    zero_residual,
)
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, Payload, get_robot

SETTINGS = MPCSettings(build=BuildOptions(compile=False))


@pytest.fixture(scope="module")
def nominal() -> NominalModel:
    return NominalModel(get_robot("panda"))


def test_builders_name_their_controllers(nominal: NominalModel) -> None:
    assert nominal_mpc(nominal, SETTINGS).name == "nominal"
    assert oracle_mpc(nominal, settings=SETTINGS).name == "oracle"
    ekf = ekf_mpc(nominal, SETTINGS)
    assert isinstance(ekf, EKFMPCController) and ekf.name == "ekf"


def test_equivalent_controllers_give_the_same_torque(nominal: NominalModel) -> None:
    q0 = nominal.spec.q_home.copy()
    t = np.arange(13)[:, None] * 0.02
    q_ref = q0 + 0.1 * np.sin(2 * t)
    qd_ref = 0.2 * np.cos(2 * t) * np.ones(7)
    ctrls: dict[str, tuple[MPCController, dict[str, np.ndarray]]] = {
        "nominal": (nominal_mpc(nominal, SETTINGS), {}),
        "oracle": (oracle_mpc(nominal, Payload(), SETTINGS), {}),
        "cadelac": (cadelac_mpc(nominal, zero_residual(), SETTINGS), {"z": np.zeros(10)}),
    }
    taus = {}
    for name, (c, ctx) in ctrls.items():
        assert c.name == name
        c.reset(q0, np.zeros(7))
        taus[name] = [c.step(q0, np.zeros(7), q_ref, qd_ref, **ctx).tau for _ in range(2)]
    for name in ("oracle", "cadelac"):
        np.testing.assert_allclose(taus[name], taus["nominal"], atol=1e-8)


def test_oracle_payload_changes_the_plan(nominal: NominalModel) -> None:
    ctrl = oracle_mpc(nominal, Payload(3.0, (0, 0, 0.1)), SETTINGS)
    q0 = nominal.spec.q_home.copy()
    ctrl.reset(q0, np.zeros(7))
    hold = (np.tile(q0, (13, 1)), np.zeros((13, 7)))
    tau = ctrl.step(q0, np.zeros(7), *hold).tau
    np.testing.assert_allclose(
        tau, nominal.with_payload(Payload(3.0, (0, 0, 0.1))).gravity(q0), atol=0.5
    )


def test_builders_reject_bad_arguments(nominal: NominalModel) -> None:
    with pytest.raises(ConfigError, match="needs residual"):
        cadelac_mpc(nominal, None, SETTINGS)
    # The context belongs to the model: the nominal MPC refuses one.
    hold = (np.tile(nominal.spec.q_home, (13, 1)), np.zeros((13, 7)))
    ctrl = nominal_mpc(nominal, SETTINGS)
    with pytest.raises(ConfigError):
        ctrl.step(nominal.spec.q_home, np.zeros(7), *hold, z=np.zeros(10))
