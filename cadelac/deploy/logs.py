"""Deploy logs in the project's formats, and the loop-timing summary.

A deploy writes, into its output directory:

* ``episodes.h5`` — the tracked episode at the MPC rate (50 Hz) in the dataset format
  (``kind = deploy-log``), sample for sample like an evaluation rollout: the state at each
  MPC instant, ``tau`` = mean total joint torque over the period (the command plus the
  robot's gravity compensation ``g_nom``, i.e. the torque in the model's convention),
  residuals from finite differences, and the extras ``compare`` reads (``tau_pred``,
  ``tau_ff``, ``ee_pos``, ``ee_ref``, timing);
* ``loop.h5`` — every 1 kHz cycle of every phase (approach, settle, track) in the same
  format, with the sent and the law torque, the feed-forward, its age and scale, the
  clamp/rate-limit flags, the wall clock and the cycle's compute time;
* ``eval_results.json`` — the evaluation results schema (so ``cadelac compare`` reads a
  deploy like a simulated evaluation, under mode ``deploy-<backend>``) with a ``deploy``
  section: loop timing, stop reason, safety counters.

Timing: the period is the wall time between successive cycle starts; jitter is its
standard deviation and ``p99 |period - 1 ms|``; a *missed* cycle is a robot-clock step of
more than one period (``sum(round(Δt / P) - 1)``); the MPC latency is the time from
publishing a sample to the loop seeing its result.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from cadelac.closed_loop import measured_record
from cadelac.deploy.loop import PHASES, TRACK, LoopResult
from cadelac.io import EpisodeRecord
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import Payload
from cadelac.scenarios.episode import PayloadEvent


def _stats(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": float("nan"), "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "p50": float(np.percentile(x, 50)),
        "p99": float(np.percentile(x, 99)),
        "max": float(x.max()),
    }


def loop_timing(result: LoopResult) -> dict[str, Any]:
    """Period, jitter, missed cycles, compute time and MPC latency of a run."""
    c, s, P = result.cycles, result.samples, result.period
    out: dict[str, Any] = {"period_nominal_ms": P * 1e3, "cycles": int(c["t"].size)}
    if c["t"].size > 1:
        per = np.diff(c["wall"]) * 1e3
        out["period_ms"] = _stats(per)
        out["jitter_ms"] = {
            "std": float(per.std()),
            "p99_abs_dev": float(np.percentile(np.abs(per - P * 1e3), 99)),
            "max_abs_dev": float(np.max(np.abs(per - P * 1e3))),
        }
        out["late_cycles"] = int(np.sum(per > 1.5 * P * 1e3))
        steps = np.diff(c["t_robot"]) / P
        out["missed_cycles"] = int(np.sum(np.maximum(np.rint(steps) - 1, 0)))
    out["missed_ticks_backend"] = result.missed_ticks
    out["compute_us"] = _stats(c["compute_us"])
    lat = (s["arrival_wall"] - s["publish_wall"]) * 1e3
    out["mpc"] = {
        "samples": int(s["k"].size),
        "answered": int(np.sum(np.isfinite(s["arrival_wall"]))),
        "latency_ms": _stats(lat),
        "solve_ms": _stats(s["total_ms"]),
        "model_ms": _stats(s["model_ms"]),
        "fallbacks": int(np.sum(s["fallback"])),
    }
    track = c["phase"] == TRACK
    out["feedforward_age_ms"] = _stats(c["ff_age"][track] * 1e3)
    out["faded_cycles"] = int(np.sum(c["ff_scale"][track] < 1.0))
    out["clamped_cycles"] = int(np.sum(c["clamped"]))
    out["rate_limited_cycles"] = int(np.sum(c["rate_limited"]))
    out["phase_cycles"] = {name: int(np.sum(c["phase"] == i)) for i, name in enumerate(PHASES)}
    return out


def _total_torque(c: dict[str, np.ndarray], gravity_compensated: bool) -> np.ndarray:
    return c["tau_cmd"] + c["g_nom"] if gravity_compensated else c["tau_cmd"]


def loop_record(
    result: LoopResult,
    nominal: NominalModel,
    payload: Payload,
    gravity_compensated: bool,
    *,
    env_id: int = 0,
    traj_id: int = 0,
    seed: int = 0,
) -> EpisodeRecord | None:
    """All cycles (1 kHz) as one episode (None when fewer than two cycles ran)."""
    c = result.cycles
    n = c["t"].size - 1  # the last cycle's state closes the previous one's finite difference
    if n < 1:
        return None
    tau = _total_torque(c, gravity_compensated)[:n]
    t = c["t"][:n]
    if n > 1 and not np.all(np.diff(t) > 0):
        # The backend repeated a robot time stamp (franky's state can lag a tick): time
        # the cycles by the wall clock instead; t_robot stays in the extras.
        track = np.flatnonzero(c["phase"][:n] == TRACK)
        w0 = c["wall"][track[0]] if track.size else c["wall"][0]
        t = c["wall"][:n] - w0
    extra = {
        k: np.asarray(c[k][:n], dtype=float)
        for k in (
            "tau_cmd",
            "tau_law",
            "g_nom",
            "ff_scale",
            "compute_us",
            "wall",
            "t_robot",
        )
    }
    extra["tau_mpc"] = np.nan_to_num(c["tau_mpc"][:n])
    extra["ff_age"] = np.nan_to_num(c["ff_age"][:n], posinf=-1.0)
    extra["phase"] = c["phase"][:n].astype(float)
    extra["clamped"] = c["clamped"][:n].astype(float)
    extra["rate_limited"] = c["rate_limited"][:n].astype(float)
    # A robot has no true acceleration: qdd_true is the measured finite difference.
    return measured_record(
        nominal,
        env_id=env_id,
        traj_id=traj_id,
        payload=payload,
        seed=seed,
        q0=c["q"][0],
        t=t,
        q=c["q"][: n + 1],
        qd=c["qd"][: n + 1],
        tau=tau,
        dt=result.period,
        q_ref=c["q_ref"][:n],
        qd_ref=c["qd_ref"][:n],
        qdd_ref=c["qdd_ref"][:n],
        extra_arrays=extra,
        extra_attrs={"stop_reason": result.stop_reason, "completed": result.completed},
    )


def _mass_schedule(t: np.ndarray, initial: Payload, events: Sequence[PayloadEvent]) -> np.ndarray:
    """The payload mass at each time ``t`` [kg]: ``initial``, then each event's from its time
    on (the loop fires an event at the first cycle at or after its time)."""
    mass = np.full(t.shape, initial.mass)
    for e in sorted(events, key=lambda e: e.time):
        mass[t >= e.time - 1e-9] = e.payload.mass
    return mass


def episode_record(
    result: LoopResult,
    nominal: NominalModel,
    payload: Payload,
    gravity_compensated: bool,
    *,
    policy: str,
    mode: str,
    env_id: int = 0,
    traj_id: int = 0,
    seed: int = 0,
    events: Sequence[PayloadEvent] = (),
) -> EpisodeRecord | None:
    """The tracking phase at the MPC rate, in the evaluation rollout's layout.

    Sample k is the MPC instant k of the tracking phase; ``tau`` is the mean total torque
    over its period, ``tau_pred`` what the policy predicted for it (reported with sample
    k + 1), ``tau_ff`` its answer to sample k (the held one if it skipped k).

    ``events``: the payload changes the world went through (the loop fired them at their
    time; a sim backend or a sim server applied them); ``payload_mass_t`` then follows them
    (the mass from each event's time on) and ``event_times``/``event_masses`` list them, as
    in an evaluation rollout. Without them the payload is ``payload`` throughout.
    """
    c, s = result.cycles, result.samples
    # A sample published in the cycle the loop stopped has no logged cycle: drop it.
    in_track = (s["phase"] == TRACK) & (s["cycle"] < c["t"].size)
    cyc = s["cycle"][in_track]
    idx = np.flatnonzero(in_track)
    track_end = (
        int(np.flatnonzero(c["phase"] == TRACK)[-1]) + 1 if np.any(c["phase"] == TRACK) else 0
    )
    # A sample needs the state that closes its period: the next sample's, else the end.
    bounds = [*cyc.tolist(), track_end if track_end < c["t"].size else c["t"].size - 1]
    K = len(cyc)
    if K >= 1 and bounds[-1] <= bounds[-2]:
        K -= 1
    if K < 1:
        return None
    total = _total_torque(c, gravity_compensated)
    tau = np.stack([total[bounds[k] : bounds[k + 1]].mean(axis=0) for k in range(K)])
    q = c["q"][bounds[: K + 1]]
    qd = c["qd"][bounds[: K + 1]]
    t = c["t"][bounds[:K]]
    dt = result.period * result.mpc_stride
    pred = np.zeros((K, nominal.nq))
    for j in range(K):
        nxt = idx[j] + 1
        if nxt < s["k"].size and np.all(np.isfinite(s["tau_pred_prev"][nxt])):
            pred[j] = s["tau_pred_prev"][nxt]
    tau_ff = np.where(
        np.isfinite(s["tau"][idx[:K]]),
        s["tau"][idx[:K]],
        np.nan_to_num(c["tau_mpc"][bounds[:K]]),
    )
    ref_i = np.clip(np.rint(t / result.period).astype(int), 0, result.reference.shape[0] - 1)
    q_ref, qd_ref, qdd_ref = (result.reference[ref_i, j] for j in range(3))
    extra = {
        "tau_pred": pred,
        "tau_ff": tau_ff,
        "ee_pos": nominal.ee_position_batch(q[:K]),
        "ee_ref": nominal.ee_position_batch(q_ref),
        "payload_mass_t": _mass_schedule(t, payload, events),
        "t_total_ms": np.nan_to_num(s["total_ms"][idx[:K]]),
        "t_model_ms": np.nan_to_num(s["model_ms"][idx[:K]]),
        "t_latency_ms": np.nan_to_num(
            (s["arrival_wall"][idx[:K]] - s["publish_wall"][idx[:K]]) * 1e3, nan=-1.0
        ),
    }
    return measured_record(
        nominal,
        env_id=env_id,
        traj_id=traj_id,
        payload=payload,
        seed=seed,
        q0=q_ref[0],
        t=t,
        q=q,
        qd=qd,
        tau=tau,
        dt=dt,
        q_ref=q_ref,
        qd_ref=qd_ref,
        qdd_ref=qdd_ref,
        extra_arrays=extra,
        extra_attrs={
            "diverged": not result.completed,
            "mode": mode,
            "policy": policy,
            "stop_reason": result.stop_reason,
            "event_times": np.asarray([e.time for e in events], dtype=float),
            "event_masses": np.asarray([e.payload.mass for e in events], dtype=float),
            "fallbacks": int(np.sum(s["fallback"])),
        },
    )
