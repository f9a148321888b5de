"""The weights as numpy: the flat vector theta, the architecture read off the shapes, and the
parametric functions bound to them (no torch)."""

from __future__ import annotations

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
