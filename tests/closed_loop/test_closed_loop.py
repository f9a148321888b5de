"""The shared closed loop: the divergence check's bounds, the loop's call order, the record."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from cadelac.closed_loop import (
    COLLECT_DIVERGENCE,
    EVAL_DIVERGENCE,
    DivergenceCheck,
    measured_record,
    run_closed_loop,
)
from cadelac.errors import ConfigError
from cadelac.robot import NominalModel, get_robot
from cadelac.robot.payload import Payload
from cadelac.robot.residual import residual_samples
from cadelac.sim.world import Measurement

NQ = 2


def world(qpos: list[float], qvel: list[float]) -> Any:
    """A stand-in for ArmSim: two arm joints in [-1, 1] rad, then any extra DOFs."""
    data = SimpleNamespace(qpos=np.array(qpos), qvel=np.array(qvel))
    spec = SimpleNamespace(q_lower=-np.ones(NQ), q_upper=np.ones(NQ))
    finite = bool(np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all())
    return SimpleNamespace(nq=NQ, data=data, spec=spec, is_finite=lambda: finite)


@pytest.mark.parametrize("check", [COLLECT_DIVERGENCE, EVAL_DIVERGENCE])
def test_both_checks_catch_a_blown_up_world(check: DivergenceCheck) -> None:
    assert not check.diverged(world([0.0, 0.5], [1.0, -19.9]))
    assert check.diverged(world([0.0, 0.5], [1.0, -20.1]))  # |qd| > 20 rad/s
    assert check.diverged(world([np.nan, 0.5], [1.0, 0.0]))
    assert check.diverged(world([0.0, 0.5], [np.inf, 0.0]))


def test_the_checks_differ_where_their_callers_need_it() -> None:
    folded = world([1.6, 0.0], [0.0, 0.0])  # 0.6 rad beyond the upper limit
    assert EVAL_DIVERGENCE.diverged(folded) and not COLLECT_DIVERGENCE.diverged(folded)
    assert not EVAL_DIVERGENCE.diverged(world([1.4, -1.4], [0.0, 0.0]))  # within 0.5 rad
    hinge = world([0.0, 0.0, 0.0], [0.0, 0.0, 25.0])  # a fast pendulum hinge, arm at rest
    assert COLLECT_DIVERGENCE.diverged(hinge) and not EVAL_DIVERGENCE.diverged(hinge)
    # A non-finite state anywhere in the world (here the hinge) ends the episode for both.
    assert EVAL_DIVERGENCE.diverged(world([0.0, 0.0, np.nan], [0.0, 0.0, 0.0]))


def test_bounds_are_validated() -> None:
    with pytest.raises(ConfigError):
        DivergenceCheck(max_speed=0.0)
    with pytest.raises(ConfigError):
        DivergenceCheck(limit_excess=-0.1)


class _Sim:
    """A 1-DOF double integrator with a counter as its 'noise', to pin the call order."""

    nq = 1

    def __init__(self) -> None:
        self.x, self.v, self.log, self.reads = 0.0, 0.0, [], 0
        self.data = SimpleNamespace(qpos=np.zeros(1), qvel=np.zeros(1))
        self.spec = SimpleNamespace(q_lower=-np.ones(1) * 1e3, q_upper=np.ones(1) * 1e3)

    def measure(self) -> Measurement:
        self.reads += 1
        self.log.append("measure")
        return Measurement(np.array([self.x]), np.array([self.v]))

    def is_finite(self) -> bool:
        return True


def test_loop_order_and_divergence_stop() -> None:
    sim = _Sim()
    seen: list[Any] = []

    def control(k: int, meas: Measurement, tau_prev: np.ndarray | None) -> np.ndarray:
        sim.log.append("control")
        seen.append(None if tau_prev is None else float(tau_prev[0]))
        return np.array([float(k + 1)])

    def actuate(k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sim.log.append("actuate")
        sim.v += u[0]
        sim.x += sim.v
        sim.data.qvel[:] = sim.v
        return u, u * 10

    def observe(k: int, q: np.ndarray, qd: np.ndarray) -> None:
        sim.log.append(f"observe{k}")

    tr = run_closed_loop(sim, 3, control, actuate, COLLECT_DIVERGENCE, observe=observe)  # type: ignore[arg-type]
    assert sim.log == [
        *("measure", "observe0", "control", "actuate"),
        *("measure", "observe1", "control", "actuate"),
        *("measure", "observe2", "control", "actuate"),
        *("measure", "observe3"),
    ]
    assert seen == [None, 1.0, 2.0]  # the torque applied over the previous period
    assert not tr.diverged and tr.periods == 3
    np.testing.assert_array_equal(tr.qd[:, 0], [0.0, 1.0, 3.0, 6.0])
    np.testing.assert_array_equal(tr.qdd_true[:, 0], [10.0, 20.0, 30.0])

    sim = _Sim()
    tr = run_closed_loop(sim, 10, control, actuate, DivergenceCheck(max_speed=5.0))  # type: ignore[arg-type]
    assert tr.diverged and tr.periods == 3  # qd = 6 after period 2
    assert sim.reads == 3  # the state after the diverged period is not measured


def test_measured_record_computes_the_residual_from_the_measured_states() -> None:
    spec = get_robot("panda")
    nominal = NominalModel(spec)
    rng = np.random.default_rng(0)
    T, nq, dt = 6, spec.nq, 0.02
    q = rng.normal(size=(T + 1, nq)) * 0.1
    qd = rng.normal(size=(T + 1, nq))
    tau = rng.normal(size=(T, nq))
    ref = rng.normal(size=(3, T, nq))
    payload = Payload(mass=1.5, com=(0.0, 0.0, 0.1))
    rec = measured_record(
        nominal,
        env_id=2,
        traj_id=1,
        payload=payload,
        seed=5,
        q0=q[0],
        t=np.arange(T) * dt,
        q=q,
        qd=qd,
        tau=tau,
        dt=dt,
        q_ref=ref[0],
        qd_ref=ref[1],
        qdd_ref=ref[2],
        extra_attrs={"diverged": False},
    )
    res = residual_samples(nominal, q, qd, tau, dt)
    np.testing.assert_array_equal(rec.q, q[:-1])
    np.testing.assert_array_equal(rec.qdd, res.qdd)
    np.testing.assert_array_equal(rec.qdd_true, res.qdd)  # no true acceleration given
    np.testing.assert_array_equal(rec.tau_res, tau - res.tau_nom)
    assert rec.payload_mass == 1.5 and rec.name == "e002_t001"
