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

from cadelac.collect.lqr import ComputedTorqueLQR
from cadelac.io import EpisodeRecord
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import Payload
from cadelac.robot.residual import residual_samples
from cadelac.sim.world import ArmSim
from cadelac.trajectories.excitation import FourierTrajectory

# Bounds beyond which an episode counts as diverged (state outside anything physical).
MAX_JOINT_SPEED = 20.0  # [rad/s]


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
) -> EpisodeOutcome:
    """Simulate ``samples`` control steps tracking ``trajectory`` with ``payload`` attached."""
    dt = sim.config.control_dt
    nq = sim.nq
    t = np.arange(samples + 1) * dt
    q_ref, qd_ref, qdd_ref = trajectory.evaluate(t)
    sim.reset(q_ref[0], qd_ref[0], payload)

    q = np.empty((samples + 1, nq))
    qd = np.empty((samples + 1, nq))
    tau = np.empty((samples, nq))
    qdd_true = np.empty((samples, nq))
    limit = controller.tau_limit
    saturated = 0
    diverged = False
    for k in range(samples + 1):
        meas = sim.measure()
        q[k], qd[k] = meas.q, meas.qd
        if k == samples:
            break
        u = controller(meas.q, meas.qd, q_ref[k], qd_ref[k], qdd_ref[k])
        saturated += bool((np.abs(u) >= limit).any())
        tau[k] = u
        qdd_true[k] = sim.step(u)
        # `not speed <= max` is also true for NaN; qpos is checked separately.
        speed = np.abs(sim.data.qvel).max()
        if not speed <= MAX_JOINT_SPEED or not np.isfinite(sim.data.qpos).all():
            diverged = True
            # Keep the arrays finite so the record validates; the episode is dropped upstream.
            q[k + 1 :], qd[k + 1 :] = q[k], 0.0
            tau[k + 1 :], qdd_true[k + 1 :] = 0.0, 0.0
            break

    res = residual_samples(nominal, q, qd, tau, dt)
    qs, qds = q[:-1], qd[:-1]
    record = EpisodeRecord(
        env_id=env_id,
        traj_id=traj_id,
        payload_mass=payload.mass,
        payload_com=payload.com_array,
        seed=seed,
        q0=trajectory.q0,
        t=t[:-1],
        q=qs,
        qd=qds,
        qdd=res.qdd,
        qdd_true=qdd_true,
        tau=tau,
        tau_nom=res.tau_nom,
        tau_res=res.tau_res,
        q_ref=q_ref[:-1],
        qd_ref=qd_ref[:-1],
        qdd_ref=qdd_ref[:-1],
        coeff_a=trajectory.a,
        coeff_b=trajectory.b,
        extra_attrs={"diverged": diverged, "saturated_fraction": saturated / samples},
    )
    return EpisodeOutcome(record, diverged, saturated / samples)
