"""One data-collection episode: an excitation reference tracked by the LQR in the simulator.

Sampling convention (documented in docs/dataset_format.md): sample ``k`` holds the measured
state ``(q_k, qd_k)`` at ``t_k = k dt`` and the torque ``tau_k`` held on ``[t_k, t_k + dt)``.
``qdd_k = (qd_{k+1} - qd_k) / dt`` is the forward difference of the *measured* velocity — the
mean acceleration produced by ``tau_k`` under the zero-order hold, available online one step
later, exactly when the history encoder sees sample ``k``. ``qdd_true_k`` is the simulator's
acceleration at ``t_k``. ``tau_nom_k = RNEA(q_k, qd_k, qdd_k)`` and ``tau_res = tau - tau_nom``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cadelac.closed_loop import COLLECT_DIVERGENCE, ZeroOrderHold, measured_record, run_closed_loop
from cadelac.control.lqr import ComputedTorqueLQR
from cadelac.io import EpisodeRecord
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import Payload
from cadelac.sim.world import ArmSim, Measurement
from cadelac.trajectories.excitation import FourierTrajectory

#: The dither's seed stream within an episode (the simulator's noise uses spawn key 1).
_DITHER_STREAM = 2


class EpisodeOutcome(NamedTuple):
    record: EpisodeRecord
    diverged: bool
    saturated_fraction: float  # share of samples with at least one clamped torque


def run_episode(
    sim: ArmSim,
    nominal: NominalModel,
    controller: ComputedTorqueLQR,
    trajectory: FourierTrajectory,
    payload: Payload,
    samples: int,
    *,
    env_id: int,
    traj_id: int,
    seed: int,
    dither: np.ndarray | None = None,
) -> EpisodeOutcome:
    """Simulate ``samples`` control steps tracking ``trajectory`` with ``payload`` attached.

    ``dither`` (nq,) [N·m]: the standard deviation of a white Gaussian torque added to the
    command at each step before the clamp
    (:attr:`~cadelac.collect.config.CollectConfig.torque_dither`), drawn from its own stream
    of ``seed``; the recorded ``tau`` is the torque applied, dither included.

    The episode diverges on :data:`~cadelac.closed_loop.COLLECT_DIVERGENCE`; a diverged
    episode is dropped upstream, and its record is padded to ``samples`` (the last state
    held, zero velocity and torque) only so that it validates.
    """
    dt = sim.config.control_dt
    t = np.arange(samples + 1) * dt
    q_ref, qd_ref, qdd_ref = trajectory.evaluate(t)
    sim.reset(q_ref[0], qd_ref[0], payload)

    limit = controller.tau_limit
    saturated = 0
    kicks = (
        None
        if dither is None
        else np.random.default_rng(
            np.random.SeedSequence(seed, spawn_key=(_DITHER_STREAM,))
        ).standard_normal((samples, len(dither)))
        * dither
    )

    def control(k: int, meas: Measurement, tau_prev: np.ndarray | None) -> np.ndarray:
        nonlocal saturated
        u = controller(meas.q, meas.qd, q_ref[k], qd_ref[k], qdd_ref[k])
        if kicks is not None:
            u = np.clip(u + kicks[k], -limit, limit)
        saturated += bool((np.abs(u) >= limit).any())
        return u

    trace = run_closed_loop(sim, samples, control, ZeroOrderHold(sim), COLLECT_DIVERGENCE)
    q, qd, tau, qdd_true = trace.q, trace.qd, trace.tau, trace.qdd_true
    if trace.diverged:
        n = trace.periods  # q[n] was not measured
        q[n:], qd[n:] = q[n - 1], 0.0
        tau[n:], qdd_true[n:] = 0.0, 0.0

    record = measured_record(
        nominal,
        env_id=env_id,
        traj_id=traj_id,
        payload=payload,
        seed=seed,
        q0=trajectory.q0,
        t=t[:-1],
        q=q,
        qd=qd,
        tau=tau,
        dt=dt,
        q_ref=q_ref[:-1],
        qd_ref=qd_ref[:-1],
        qdd_ref=qdd_ref[:-1],
        qdd_true=qdd_true,
        coeff_a=trajectory.a,
        coeff_b=trajectory.b,
        extra_attrs={"diverged": trace.diverged, "saturated_fraction": saturated / samples},
    )
    return EpisodeOutcome(record, trace.diverged, saturated / samples)
