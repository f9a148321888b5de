"""The registry builds every controller; CaDeLaC with a zero residual and the oracle with no
payload act exactly like the nominal MPC."""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.control import (
    BuildOptions,
    MPCSettings,
    available_controllers,
    make_controller,
    zero_residual,
)
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, Payload, get_robot

SETTINGS = MPCSettings(build=BuildOptions(compile=False))


@pytest.fixture(scope="module")
def nominal() -> NominalModel:
    return NominalModel(get_robot("panda"))


def test_registry_names() -> None:
    assert available_controllers() == ["cadelac", "ekf", "nominal", "oracle"]


def test_equivalent_controllers_give_the_same_torque(nominal: NominalModel) -> None:
    q0 = nominal.spec.q_home.copy()
    t = np.arange(13)[:, None] * 0.02
    q_ref = q0 + 0.1 * np.sin(2 * t)
    qd_ref = 0.2 * np.cos(2 * t) * np.ones(7)
    ctrls = {
        "nominal": (make_controller("nominal", settings=SETTINGS, nominal=nominal), {}),
        "oracle": (
            make_controller("oracle", settings=SETTINGS, nominal=nominal, payload=Payload()),
            {},
        ),
        "cadelac": (
            make_controller(
                "cadelac", settings=SETTINGS, nominal=nominal, residual=zero_residual()
            ),
            {"z": np.zeros(10)},
        ),
    }
    taus = {}
    for name, (c, ctx) in ctrls.items():
        assert c.name == name
        c.reset(q0, np.zeros(7))
        taus[name] = [c.step(q0, np.zeros(7), q_ref, qd_ref, **ctx).tau for _ in range(2)]
    for name in ("oracle", "cadelac"):
        np.testing.assert_allclose(taus[name], taus["nominal"], atol=1e-8)


def test_oracle_payload_changes_the_plan(nominal: NominalModel) -> None:
    ctrl = make_controller(
        "oracle", settings=SETTINGS, nominal=nominal, payload=Payload(3.0, (0, 0, 0.1))
    )
    q0 = nominal.spec.q_home.copy()
    ctrl.reset(q0, np.zeros(7))
    hold = (np.tile(q0, (13, 1)), np.zeros((13, 7)))
    tau = ctrl.step(q0, np.zeros(7), *hold).tau
    np.testing.assert_allclose(
        tau, nominal.with_payload(Payload(3.0, (0, 0, 0.1))).gravity(q0), atol=0.5
    )


def test_factory_rejects_bad_arguments(nominal: NominalModel) -> None:
    with pytest.raises(ConfigError):
        make_controller("mystery", nominal=nominal)
    with pytest.raises(ConfigError):
        make_controller("cadelac", settings=SETTINGS, nominal=nominal)
    with pytest.raises(ConfigError):
        make_controller("nominal", settings=SETTINGS, nominal=nominal, payload=Payload(1.0))
    ekf = make_controller("ekf", settings=SETTINGS, nominal=nominal)
    hold = (np.tile(nominal.spec.q_home, (13, 1)), np.zeros((13, 7)))
    with pytest.raises(ConfigError):
        ekf.step(nominal.spec.q_home, np.zeros(7), *hold, tau_ext=np.zeros(7))
