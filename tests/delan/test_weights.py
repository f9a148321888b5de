"""The weights as numpy: the flat vector theta, the architecture read off the shapes, and the
parametric functions bound to them (no torch)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from delan_test_support import weights

from cadelac.delan import DeLaNWeights, parametric_residual_casadi, residual_casadi
from cadelac.errors import ConfigError


def test_flat_round_trip_and_architecture() -> None:
    w = weights()
    arch = w.architecture
    assert arch.inertia.widths == (8, 5, 4, 6) and arch.potential.widths == (8, 5, 4, 1)
    assert (arch.n_in, arch.n_tril) == (8, 6)
    theta = w.flat()
    inertia, potential = 45 + 24 + 4 * 6 + 6, 45 + 24 + 4 + 1  # W and b per layer
    assert theta.shape == (arch.n_theta,) == (inertia + potential + 1,)
    back = DeLaNWeights.from_flat(arch, theta)
    np.testing.assert_array_equal(back.flat(), theta)
    assert back.architecture == arch and back.potential_scale == 2.5
    np.testing.assert_array_equal(w.tril_rows, [0, 1, 2, 1, 2, 2])
    np.testing.assert_array_equal(w.tril_cols, [0, 1, 2, 0, 0, 1])
    with pytest.raises(ConfigError):
        DeLaNWeights.from_flat(arch, theta[:-1])
    with pytest.raises(ConfigError):
        DeLaNWeights.from_flat(arch, np.r_[theta[:-1], np.nan])


@pytest.mark.parametrize("act", ["tanh", "softplus"])
def test_parametric_functions_bound_to_the_weights_match_the_constant_ones(act: str) -> None:
    w = weights(1, act)
    const, par = residual_casadi(w), parametric_residual_casadi(w)
    assert par.theta is not None and par.tau_res.name_in()[-1] == "theta"
    assert parametric_residual_casadi(w.architecture).tau_res is par.tau_res
    rng = np.random.default_rng(2)
    q, qd, qdd, z = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), rng.normal(size=2)
    np.testing.assert_allclose(
        np.array(par.tau_res(q, qd, qdd, z, par.theta)),
        np.array(const.tau_res(q, qd, qdd, z)),
        atol=1e-12,
        rtol=0,
    )
    with pytest.raises(ConfigError):
        par.bind(weights(1, act, nq=2))


def test_friction_gains_ride_at_the_end_of_theta() -> None:
    """With the friction term, theta ends with b then f; without, the paper's layout and
    architecture key are unchanged, and v_s does not tell two such architectures apart."""
    w = weights()
    b, f = np.array([0.21, 0.0, 0.3]), np.array([1.137, 0.44, 0.0])
    wf = dataclasses.replace(w, friction_viscous=b, friction_coulomb=f, friction_velocity=0.05)
    arch, arch_f = w.architecture, wf.architecture
    assert "friction" not in arch.key()
    other = dataclasses.replace(w, friction_velocity=0.5).architecture  # v_s without the term
    assert other == arch and other.key() == arch.key()
    assert "friction=viscous_coulomb:0.05" in arch_f.key()
    theta = wf.flat()
    assert theta.shape == (arch_f.n_theta,) == (arch.n_theta + 6,)
    np.testing.assert_array_equal(theta[: arch.n_theta], w.flat())
    np.testing.assert_array_equal(theta[-6:], np.r_[b, f])
    back = DeLaNWeights.from_flat(arch_f, theta)
    assert back.architecture == arch_f
    np.testing.assert_array_equal(back.flat(), theta)
    # d~ = b qd + f tanh(qd / v_s), in both forms of the functions
    qd = np.array([0.5, -0.02, 2.0])
    expected = b * qd + f * np.tanh(qd / 0.05)
    np.testing.assert_allclose(np.array(residual_casadi(wf).d_res(qd)).ravel(), expected)
    par = parametric_residual_casadi(wf)
    np.testing.assert_allclose(np.array(par.d_res(qd, par.theta)).ravel(), expected)
    np.testing.assert_array_equal(np.array(residual_casadi(w).d_res(qd)).ravel(), 0.0)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"friction_viscous": np.array([0.1, -0.1, 0.0])}, "viscous friction gains"),
        ({"friction_coulomb": np.array([0.1, 0.1])}, "Coulomb friction gains"),
        ({"friction_coulomb": None}, "both"),
        ({"friction_velocity": 0.0}, "friction_velocity"),
        ({"friction_velocity": float("nan")}, "friction_velocity"),
    ],
)
def test_bad_friction_is_refused(change: dict, match: str) -> None:
    good = {
        "friction_viscous": np.full(3, 0.2),
        "friction_coulomb": np.full(3, 0.5),
        "friction_velocity": 0.1,
    }
    with pytest.raises(ConfigError, match=match):
        dataclasses.replace(weights(), **{**good, **change}).architecture  # noqa: B018
