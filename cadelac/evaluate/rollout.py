"""Closed-loop rollouts of a :class:`~cadelac.policies.Policy` in the simulator.

Two execution modes:

* ``direct`` — the policy's torque is applied with zero-order hold for the control period
  (the paper's simulation study);
* ``robot`` — the paper's hardware law: a 1 kHz inner loop applies
  ``tau_cmd = tau_MPC + Kp (q_ref - q) + Kd (qd_ref - qd)`` with the policy's feed-forward
  updated at 50 Hz (the simulator has no internal gravity compensation, so nothing is
  subtracted here; see ``cadelac.deploy`` for the robot version).

The control period itself is :func:`cadelac.closed_loop.run_closed_loop`, the loop
``collect`` runs too. A rollout that leaves any physical bound
(:data:`~cadelac.closed_loop.EVAL_DIVERGENCE`: non-finite state, |qd| > 20 rad/s, a joint
more than 0.5 rad beyond its limits) stops and is reported as diverged, with the samples
recorded until the last one before the divergence (the period that blew up is not scored).
Its metrics are those of the part it ran; :mod:`cadelac.results.statistics` and ``compare``
keep diverged episodes out of the subset on which controllers are compared.

An episode with a swinging payload (``EpisodeSpec.pendulum``) needs a world built with
``SimConfig(pendulum=True)``; the oracle is then told its rigid equivalent (the mass at the
pivot, all a rigid model can know), which is also the logged ``payload_mass``/``payload_com``,
and the hinge angles are logged as ``pendulum_angle`` (T, 2) [rad].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from cadelac.closed_loop import (
    EVAL_DIVERGENCE,
    HardwareLaw,
    ZeroOrderHold,
    measured_record,
    run_closed_loop,
)
from cadelac.closed_loop.loop import Actuate
from cadelac.config import bounded, check_fields
from cadelac.io import EpisodeRecord
from cadelac.policies import PAPER_KD, PAPER_KP, Policy
from cadelac.robot.nominal import NominalModel
from cadelac.scenarios import EpisodeSpec
from cadelac.sim.pendulum import rigid_equivalent
from cadelac.sim.world import ArmSim, Measurement

Mode = Literal["direct", "robot"]


@dataclass(frozen=True)
class RolloutSettings:
    mode: Mode = "direct"
    horizon: int = bounded(12, ge=1, le=500)
    kp: tuple[float, ...] = bounded(PAPER_KP, ge=0.0, le=1e5)  # [N·m/rad]
    kd: tuple[float, ...] = bounded(PAPER_KD, ge=0.0, le=1e4)  # [N·m·s/rad]
    # Control steps run before t = 0 on the reference at negative times (at rest for the
    # task scenarios, the periodic excitation for chirp), so that a history-based policy
    # starts the scored part with a full window; excluded from the log and the metrics.
    warmup_steps: int = bounded(15, ge=0, le=10_000)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class RolloutResult:
    record: EpisodeRecord
    diverged: bool
    total_ms: np.ndarray  # (T,)
    model_ms: np.ndarray  # (T,)
    fallbacks: int
    statuses: dict[str, int]


def rollout(
    sim: ArmSim,
    nominal: NominalModel,
    policy: Policy,
    episode: EpisodeSpec,
    settings: RolloutSettings,
) -> RolloutResult:
    """Run ``episode`` with ``policy`` in ``sim`` and log it in the dataset format."""
    dt = sim.config.control_dt
    W = settings.warmup_steps
    T = round(episode.duration / dt) + W  # steps simulated, warm-up included
    N = settings.horizon
    t = (np.arange(T + N + 1) - W) * dt
    q_ref, qd_ref, qdd_ref = episode.reference.evaluate(t)
    tau_max = nominal.spec.tau_limit

    sim.reset(q_ref[0], qd_ref[0], episode.payload, episode.pendulum)
    policy.set_true_payload(rigid_equivalent(episode.payload, episode.pendulum))
    policy.reset(q_ref[0], qd_ref[0])

    tau_ff = np.zeros((T, sim.nq))
    tau_pred = np.zeros((T, sim.nq))
    ee_pos = np.zeros((T, 3))
    mass = np.zeros(T)
    swing = np.zeros((T, 2))
    z_log: list[np.ndarray | None] = [None] * T
    total_ms = np.zeros(T)
    model_ms = np.zeros(T)
    fallbacks = 0
    statuses: dict[str, int] = {}
    events = list(episode.events)

    def observe(k: int, q: np.ndarray, qd: np.ndarray) -> None:
        if k > 0:
            # The residual of sample k-1 is known now; predict it with the context the
            # policy used at k-1 (before act() below updates it).
            qdd_prev = (qd[k] - qd[k - 1]) / dt
            tau_pred[k - 1] = policy.predicted_residual(q[k - 1], qd[k - 1], qdd_prev)

    def control(k: int, meas: Measurement, tau_prev: np.ndarray | None) -> np.ndarray:
        nonlocal fallbacks
        while events and events[0].time <= t[k] + 1e-12:
            ev = events.pop(0)
            sim.set_payload(ev.payload)
            policy.set_true_payload(rigid_equivalent(ev.payload, episode.pendulum))
        mass[k] = sim.payload.mass + (sim.pendulum.mass if sim.pendulum else 0.0)
        swing[k] = sim.pendulum_angles()
        ee_pos[k] = sim.ee_position()
        step = policy.act(
            meas.q,
            meas.qd,
            q_ref[k : k + N + 1],
            qd_ref[k : k + N + 1],
            qdd_ref[k : k + N + 1],
            tau_prev,
        )
        z_log[k] = policy.context()
        u = np.clip(np.nan_to_num(step.tau), -tau_max, tau_max)
        tau_ff[k] = u
        total_ms[k], model_ms[k] = step.total_ms, step.model_ms
        if k >= W:  # counts, like the metrics, cover the scored part only
            fallbacks += bool(step.fallback)
            statuses[step.status] = statuses.get(step.status, 0) + 1
        return u

    actuate: Actuate
    if settings.mode == "direct":
        actuate = ZeroOrderHold(sim)
    else:
        kp, kd = np.asarray(settings.kp), np.asarray(settings.kd)
        actuate = HardwareLaw(sim, episode.reference, t, kp, kd, tau_max)
    trace = run_closed_loop(sim, T, control, actuate, EVAL_DIVERGENCE, observe=observe)
    q, qd, tau, qdd_true = trace.q, trace.qd, trace.tau, trace.qdd_true
    n_rec = trace.periods
    if trace.diverged:
        # The period that blew up is not scored: its closing state (and so its acceleration
        # and residual) is the divergence itself, and no residual was predicted for it. The
        # record ends with the last period whose closing state was measured normally, the
        # same cut for every array. Only a divergence within the very first period keeps it
        # (a record needs a sample), with its closing state made finite.
        if n_rec > 1:
            n_rec -= 1
        else:
            meas = sim.measure()
            q[n_rec] = np.nan_to_num(meas.q)
            qd[n_rec] = np.nan_to_num(meas.qd)

    # Scored samples: from t = 0 on (unless the rollout diverged within the warm-up).
    s0 = W if n_rec > W else 0
    sl = slice(s0, n_rec)
    ee_ref = nominal.ee_position_batch(q_ref[sl])
    extra = {
        "tau_pred": tau_pred[sl],
        "tau_ff": tau_ff[sl],
        "ee_pos": ee_pos[sl],
        "ee_ref": ee_ref,
        "payload_mass_t": mass[sl],
        "t_total_ms": total_ms[sl],
        "t_model_ms": model_ms[sl],
    }
    if episode.pendulum is not None:
        extra["pendulum_angle"] = swing[sl]
    z_rows = z_log[sl]
    if z_rows and all(z is not None for z in z_rows):
        # The context the policy decided sample k with (the one tau_pred[k] used).
        extra["z"] = np.stack([np.asarray(z, dtype=float) for z in z_rows])
    rigid = rigid_equivalent(episode.payload, episode.pendulum)
    ev_t = np.array([e.time for e in episode.events], dtype=float)
    ev_m = np.array([e.payload.mass for e in episode.events], dtype=float)
    ev_c = np.array([e.payload.com_array for e in episode.events], dtype=float).reshape(-1, 3)
    record = measured_record(
        nominal,
        env_id=episode.env_id,
        traj_id=episode.traj_id,
        payload=rigid,
        seed=episode.seed,
        q0=q_ref[s0],
        t=t[sl],
        q=q[s0 : n_rec + 1],
        qd=qd[s0 : n_rec + 1],
        tau=tau[sl],
        dt=dt,
        q_ref=q_ref[sl],
        qd_ref=qd_ref[sl],
        qdd_ref=qdd_ref[sl],
        qdd_true=qdd_true[sl],
        extra_arrays=extra,
        extra_attrs={
            "diverged": trace.diverged,
            "mode": settings.mode,
            "policy": policy.name,
            "event_times": ev_t if ev_t.size else np.zeros(0),
            "event_masses": ev_m if ev_m.size else np.zeros(0),
            "event_coms": ev_c,
            "fallbacks": fallbacks,
        },
    )
    return RolloutResult(record, trace.diverged, total_ms[sl], model_ms[sl], fallbacks, statuses)
