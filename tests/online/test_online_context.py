"""The online context ``z_k``: the residual history as in training, and its 2 Hz low-pass.

* LowPass: ``y_n = 1 - (1 - a)^n`` for a unit step with ``a = dt / (dt + 1/(2π f_c))``, which
  tends to the continuous ``1 - exp(-t/τ)``, ``τ = 1/(2π f_c)``; the gain at ``f_c`` is
  ``1/√2``.
* ResidualHistory after the push at step k: rows ``[q_j, qd_j, tau_j - RNEA(q_j, qd_j,
  (qd_{j+1} - qd_j)/dt)]`` for ``j = k - n_h .. k - 1``, oldest first, padded with the oldest.
"""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.errors import ConfigError
from cadelac.online.context import ContextEstimator, LowPass, ResidualHistory
from cadelac.robot import NominalModel, Payload, RobotSpec
from cadelac.robot.residual import residual_samples
from cadelac.sim import ArmSim, SimConfig

DT = 0.02


@pytest.mark.parametrize(("cutoff", "dt"), [(2.0, 0.02), (2.0, 1e-3), (10.0, 1e-3)])
def test_lowpass_step_response(cutoff: float, dt: float) -> None:
    f = LowPass(cutoff, dt)
    a = dt / (dt + 1.0 / (2 * np.pi * cutoff))
    assert f.alpha == pytest.approx(a)
    assert f(np.zeros(3))[0] == 0.0  # the first value initialises the state
    n = np.arange(1, 400)
    y = np.array([f(np.ones(3))[1] for _ in n])
    np.testing.assert_allclose(y, 1.0 - (1.0 - a) ** n, rtol=1e-12)
    # The continuous first-order response, to the discretisation error of a ≈ dt/τ.
    tau = 1.0 / (2 * np.pi * cutoff)
    np.testing.assert_allclose(y, 1.0 - np.exp(-n * dt / tau), atol=0.5 * dt / tau)


def test_lowpass_gain_at_its_cutoff() -> None:
    cutoff, dt = 2.0, 1e-3
    f = LowPass(cutoff, dt)
    t = np.arange(0.0, 5.0, dt)
    x = np.sin(2 * np.pi * cutoff * t)
    y = np.array([f(np.array([v]))[0] for v in x])
    gain = np.abs(y[t > 2.0]).max()
    assert gain == pytest.approx(1 / np.sqrt(2), rel=0.01)
    slow = LowPass(cutoff, dt)
    ys = np.array([slow(np.array([v]))[0] for v in np.sin(2 * np.pi * 0.1 * t)])
    assert np.abs(ys[t > 2.0]).max() > 0.99  # well below the cutoff: passed


def test_lowpass_reset_and_arguments() -> None:
    f = LowPass(2.0, DT)
    f(np.ones(2))
    f(np.zeros(2))
    f.reset()
    np.testing.assert_array_equal(f(np.full(2, 5.0)), [5.0, 5.0])
    out = f(np.full(2, 5.0))
    out[:] = -1  # a copy, not the state
    assert f.y is not None and f.y[0] == 5.0
    for bad in [(0.0, DT), (2.0, 0.0), (-1.0, DT)]:
        with pytest.raises(ConfigError):
            LowPass(*bad)


@pytest.fixture(scope="module")
def sequence(
    panda_spec: RobotSpec, panda_nominal: NominalModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A loaded arm under random torques about gravity: q, qd (T + 1, 7) and tau (T, 7)."""
    sim = ArmSim(panda_spec, SimConfig(world="ideal"), nominal=panda_nominal)
    sim.reset(panda_spec.q_home, payload=Payload(2.0, (0.0, 0.1, 0.1)))
    rng = np.random.default_rng(0)
    T = 25
    q, qd, tau = np.zeros((T + 1, 7)), np.zeros((T + 1, 7)), np.zeros((T, 7))
    for k in range(T):
        q[k], qd[k] = sim.q, sim.qd
        tau[k] = panda_nominal.gravity(q[k]) + rng.uniform(-2, 2, 7)
        sim.step(tau[k])
    q[T], qd[T] = sim.q, sim.qd
    return q, qd, tau


def test_residual_history_is_the_nh_samples_before_the_step(
    sequence: tuple[np.ndarray, np.ndarray, np.ndarray], panda_nominal: NominalModel
) -> None:
    q, qd, tau = sequence
    n_h = 6
    res = residual_samples(panda_nominal, q, qd, tau, DT).tau_res  # offline, as in training
    rows = np.hstack([q[:-1], qd[:-1], res])
    assert np.abs(res).max() > 1.0  # the payload is seen
    hist = ResidualHistory(panda_nominal, n_h, DT)
    for k in range(q.shape[0]):
        hist.push(q[k], qd[k], None if k == 0 else tau[k - 1])
        w = hist.window()
        if k == 0:
            assert w is None  # no residual is known before the second sample
            continue
        assert w is not None and w.shape == (n_h, 21)
        known = rows[max(0, k - n_h) : k]  # samples k - n_h .. k - 1
        expected = np.vstack([np.tile(known[0], (n_h - len(known), 1)), known])
        np.testing.assert_allclose(w, expected, atol=1e-10)
    hist.reset()
    assert hist.window() is None


def test_history_skips_a_step_without_applied_torque(
    sequence: tuple[np.ndarray, np.ndarray, np.ndarray], panda_nominal: NominalModel
) -> None:
    q, qd, tau = sequence
    hist = ResidualHistory(panda_nominal, 4, DT)
    hist.push(q[0], qd[0], None)
    hist.push(q[1], qd[1], None)  # no torque known: no row, but the sample is kept
    hist.push(q[2], qd[2], tau[1])
    w = hist.window()
    assert w is not None
    expected = np.concatenate(
        [q[1], qd[1], tau[1] - panda_nominal.rnea(q[1], qd[1], (qd[2] - qd[1]) / DT)]
    )
    np.testing.assert_allclose(w, np.tile(expected, (4, 1)), atol=1e-10)


def test_context_estimator_filters_the_encoding(
    sequence: tuple[np.ndarray, np.ndarray, np.ndarray], panda_nominal: NominalModel
) -> None:
    q, qd, tau = sequence
    n_h, nz = 5, 3
    calls: list[np.ndarray] = []

    def encode(window: np.ndarray) -> np.ndarray:
        calls.append(window.copy())
        res = window[:, 14:]
        return np.array([res.mean(), res[-1, 3], window.shape[0]])

    est = ContextEstimator(panda_nominal, encode, n_h, nz, DT, cutoff_hz=2.0)
    hist = ResidualHistory(panda_nominal, n_h, DT)
    ref = LowPass(2.0, DT)
    for k in range(q.shape[0]):
        tau_prev = None if k == 0 else tau[k - 1]
        z = est.update(q[k], qd[k], tau_prev)
        hist.push(q[k], qd[k], tau_prev)
        w = hist.window()
        if w is None:
            np.testing.assert_array_equal(z, np.zeros(nz))
            continue
        np.testing.assert_allclose(calls[-1], w)
        np.testing.assert_allclose(z, ref(encode(w)), rtol=1e-12)
        calls.pop()
    assert len(calls) == q.shape[0] - 1  # one encoding per step once a residual exists
    assert z[2] == pytest.approx(n_h)
    # Reset: back to zero context and an empty history.
    z[:] = 99.0  # a copy
    assert est.z[0] != 99.0
    est.reset()
    np.testing.assert_array_equal(est.update(q[0], qd[0], None), np.zeros(nz))
