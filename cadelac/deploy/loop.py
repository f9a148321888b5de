"""The 1 kHz deploy loop: approach, settle, track, stop.

One torque-control session runs four phases, each cycle computing the paper's law
(:func:`~cadelac.deploy.law.hardware_torque`) with the robot frame's feed-forward faded by
the watchdog:

    tau_ff = g_nom(q) + s(age) (tau_MPC - g_nom(q))
    tau    = tau_ff + Kp (q_ref - q) + Kd (qd_ref - qd) - g_nom(q)      (then clamp, rate limit)

1. **approach** (no MPC, ``s = 0``): a minimum-jerk joint move from wherever the arm is to
   the reference's start, ``T = max(T_min, 1.875 max|Δq| / v_max)``, with stiff gains;
2. **settle** (MPC running on the held start pose): the gains blend linearly from the
   approach gains to the paper's over ``settle_time`` while the policy's history fills;
3. **track**: the reference, MPC samples every ``mpc_dt`` (its state, the mean torque of the
   last period and the reference at ``t + i mpc_dt``, i = 0..N);
4. **stop**: the backend's controlled stop (damping to rest), also after any guard, the
   watchdog, Ctrl-C (SIGINT sets a flag the loop checks each cycle) or an exception.

Every cycle is logged (state, reference, law and sent torque, feed-forward age and scale,
compute time); every MPC sample with its latency.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.deploy.feedforward import FeedForward, FFResult, Sample
from cadelac.deploy.reference import DeployReference
from cadelac.deploy.robots.base import JointCommand, Robot, RobotState
from cadelac.deploy.safety import SafetyConfig, SafetyLimits, StateGuard, Watchdog
from cadelac.errors import ConfigError
from cadelac.policies.law import PAPER_KD, PAPER_KP, hardware_torque
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import Payload
from cadelac.trajectories.sampled import MinJerkSegments

APPROACH, SETTLE, TRACK = 0, 1, 2
PHASES = ("approach", "settle", "track")
APPROACH_KP = (300.0, 300.0, 300.0, 300.0, 80.0, 60.0, 20.0)  # [N·m/rad]
APPROACH_KD = (30.0, 30.0, 30.0, 30.0, 5.0, 4.0, 1.5)  # [N·m·s/rad]
# Softer than Franka's example gains: explicit 1 kHz integration of an arm without motor
# armature (the sim backend) is unstable for kd > ~13 on the wrist (kd dt / I_7 < 2).


MAX_KP = 1000.0  # [N·m/rad]: above Franka's own joint-impedance examples (600)
MAX_KD = 100.0  # [N·m·s/rad]
MAX_APPROACH_SPEED = 1.0  # [rad/s]: the move to the start is never a fast motion


@dataclass(frozen=True)
class LoopConfig:
    """Settings of the deploy loop.

    Every field is checked finite and in its range at construction
    (:func:`~cadelac.config.check_fields`), then the gain vectors for equal lengths.

    Attributes:
        kp, kd: feedback gains of the law during tracking (paper, Appendix B), each in
            [0, 1000] N·m/rad and [0, 100] N·m·s/rad.
        mpc_dt: feed-forward sample period [s], in (0, 0.1], a multiple of the robot's 1 ms
            cycle (checked against the backend's period before anything connects).
        horizon: MPC horizon N, in [1, 200].
        approach_speed: peak joint speed of the move to the start [rad/s], in (0, 1].
        approach_min_time: shortest move to the start [s], in [0, 60].
        approach_kp, approach_kd: gains of the move to the start (same ranges as kp, kd).
        settle_time: hold at the start with the MPC running before tracking [s], in [0, 60].
        safety: clamp, rate limit, guards and watchdog.
    """

    kp: tuple[float, ...] = bounded(PAPER_KP, ge=0.0, le=MAX_KP)
    kd: tuple[float, ...] = bounded(PAPER_KD, ge=0.0, le=MAX_KD)
    mpc_dt: float = bounded(0.02, gt=0.0, le=0.1)
    horizon: int = bounded(12, ge=1, le=200)
    approach_speed: float = bounded(0.3, gt=0.0, le=MAX_APPROACH_SPEED)
    approach_min_time: float = bounded(1.0, ge=0.0, le=60.0)
    approach_kp: tuple[float, ...] = bounded(APPROACH_KP, ge=0.0, le=MAX_KP)
    approach_kd: tuple[float, ...] = bounded(APPROACH_KD, ge=0.0, le=MAX_KD)
    settle_time: float = bounded(0.5, ge=0.0, le=60.0)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        sizes = {n: len(getattr(self, n)) for n in ("kp", "kd", "approach_kp", "approach_kd")}
        if len(set(sizes.values())) != 1 or not self.kp:
            raise ConfigError(
                "kp, kd, approach_kp and approach_kd need one value per joint each, got "
                + ", ".join(f"{n}: {k}" for n, k in sizes.items())
            )

    def check_for(self, nq: int, period: float) -> int:
        """The MPC stride ``mpc_dt / period``; refuses gains of the wrong size for ``nq``
        joints and an ``mpc_dt`` that is not a whole number of robot cycles."""
        if len(self.kp) != nq:
            raise ConfigError(f"kp, kd and the approach gains need {nq} values, got {len(self.kp)}")
        if len(self.safety.stop_damping) < nq:
            raise ConfigError(
                f"stop_damping needs {nq} values, got {len(self.safety.stop_damping)}"
            )
        stride = round(self.mpc_dt / period)
        if stride < 1 or abs(stride * period - self.mpc_dt) > 1e-9:
            raise ConfigError(f"mpc_dt {self.mpc_dt} s is not a multiple of the {period} s cycle")
        return stride


@dataclass
class LoopResult:
    """What happened: per-cycle and per-sample arrays and why the loop ended."""

    cycles: dict[str, np.ndarray]
    samples: dict[str, np.ndarray]
    statuses: list[str]
    stop_reason: str
    completed: bool
    error: BaseException | None
    reference: np.ndarray  # (T_track + tail, 3, nq) q, qd, qdd on the 1 kHz grid
    period: float
    mpc_stride: int
    missed_ticks: int

    @property
    def n_cycles(self) -> int:
        return int(self.cycles["t"].size)


class _Interrupt:
    """SIGINT → flag (main thread only), so Ctrl-C never raises inside a robot call."""

    def __init__(self) -> None:
        self.flag = False

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, frame: Any) -> None:
            self.flag = True

        old = signal.signal(signal.SIGINT, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, old)


class _Buffers:
    """Preallocated per-cycle and per-sample logs."""

    def __init__(self, n: int, m: int, nq: int) -> None:
        z = lambda *s: np.full(s, np.nan)  # noqa: E731
        self.c = {
            "t_robot": z(n),
            "wall": z(n),
            "phase": np.zeros(n, dtype=np.int8),
            "q": z(n, nq),
            "qd": z(n, nq),
            "q_ref": z(n, nq),
            "qd_ref": z(n, nq),
            "qdd_ref": z(n, nq),
            "tau_cmd": z(n, nq),
            "tau_law": z(n, nq),
            "tau_mpc": z(n, nq),
            "g_nom": z(n, nq),
            "ff_scale": z(n),
            "ff_age": z(n),
            "compute_us": z(n),
            "clamped": np.zeros(n, dtype=bool),
            "rate_limited": np.zeros(n, dtype=bool),
        }
        self.s = {
            "k": np.zeros(m, dtype=np.int64),
            "cycle": np.zeros(m, dtype=np.int64),
            "t": z(m),
            "phase": np.zeros(m, dtype=np.int8),
            "publish_wall": z(m),
            "arrival_wall": z(m),
            "done_wall": z(m),
            "total_ms": z(m),
            "model_ms": z(m),
            "fallback": np.zeros(m, dtype=bool),
            "iterations": np.zeros(m, dtype=np.int64),
            "tau": z(m, nq),
            "tau_pred_prev": z(m, nq),
        }
        self.statuses = [""] * m
        self.n = 0
        self.m = 0

    def trimmed(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], list[str]]:
        return (
            {k: v[: self.n] for k, v in self.c.items()},
            {k: v[: self.m] for k, v in self.s.items()},
            self.statuses[: self.m],
        )


def run_loop(
    robot: Robot,
    feedforward: FeedForward,
    reference: DeployReference,
    nominal: NominalModel,
    config: LoopConfig,
    *,
    on_payload: Callable[[Payload], None] | None = None,
) -> LoopResult:
    """Run one deploy episode on a connected ``robot``; always ends with the robot stopped.

    ``feedforward`` must be started. ``on_payload`` is called at the reference's payload
    events (simulated backends attach the payload; a real robot cannot).
    """
    P = robot.period
    nq, N = nominal.nq, config.horizon
    stride = config.check_for(nq, P)
    limits = SafetyLimits.for_robot(nominal.spec, config.safety)
    guard = StateGuard(limits)
    watchdog = Watchdog(config.safety.stale_after, config.safety.decay_time)
    kp, kd = np.asarray(config.kp, dtype=float), np.asarray(config.kd, dtype=float)
    kp_a, kd_a = np.asarray(config.approach_kp, float), np.asarray(config.approach_kd, float)

    n_track = round(reference.duration / P)
    grid = np.arange(n_track + stride * (N + 1) + 1) * P
    Q, QD, QDD = reference.evaluate(grid)
    n_settle = round(config.settle_time / P)
    events = sorted(reference.events, key=lambda e: e.time)

    interrupt = _Interrupt()
    state = robot.read_state()
    dq = Q[0] - state.q
    T_a = max(config.approach_min_time, 1.875 * float(np.max(np.abs(dq))) / config.approach_speed)
    n_app = int(np.ceil(T_a / P)) + 1
    QA, QDA, _ = MinJerkSegments([(0.0, T_a, state.q.copy(), Q[0].copy())]).evaluate(
        np.arange(n_app) * P
    )
    # Room for a robot clock that runs slower than the loop (a simulator behind real time).
    n_max = 2 * (n_app + n_settle + n_track) + 2000
    buf = _Buffers(n_max, n_max // stride + 10, nq)
    zeros = np.zeros(nq)
    hold_q, hold_zero = Q[0].copy(), np.zeros((N + 1, nq))
    hold_refs = np.tile(Q[0], (N + 1, 1))

    reason, completed, error = "", False, None
    tau_mpc: np.ndarray | None = None
    ff_t = -np.inf
    tau_sum, tau_count = zeros.copy(), 0
    k_seq = 0  # samples published so far (the policy's step index)
    k_phase = 0  # samples published in the current phase
    phase = APPROACH
    settle_t0 = track_t0 = np.inf
    with interrupt.installed():
        try:
            state = robot.start_control()
            phase_t0 = state.time
            c = 0
            while True:
                wall = time.perf_counter()
                if interrupt.flag:
                    reason = "interrupted (Ctrl-C)"
                    break
                if c >= n_max:
                    reason = "cycle budget exhausted"
                    break
                q, qd = state.q, state.qd
                # --- phase bookkeeping and the reference at this cycle
                if phase == APPROACH:
                    i = round((state.time - phase_t0) / P)
                    if i >= n_app - 1:
                        phase, settle_t0, k_phase = SETTLE, state.time, 0
                if phase == SETTLE:
                    i = round((state.time - settle_t0) / P)
                    if i >= n_settle:
                        phase, track_t0, k_phase = TRACK, state.time, 0
                if phase == TRACK:
                    i = round((state.time - track_t0) / P)
                    if i >= n_track:
                        completed, reason = True, "completed"
                        break
                    while events and events[0].time <= i * P + 1e-9:
                        ev = events.pop(0)
                        if on_payload is not None:
                            on_payload(ev.payload)
                if phase == APPROACH:
                    j = min(i, n_app - 1)
                    q_r, qd_r, w = QA[j], QDA[j], 0.0
                elif phase == SETTLE:
                    q_r, qd_r, w = hold_q, zeros, (i / n_settle if n_settle else 1.0)
                else:
                    q_r, qd_r, w = Q[i], QD[i], 1.0
                # --- feed-forward: publish a sample every mpc_dt, take the newest result
                if phase == APPROACH:
                    age, scale = np.inf, 0.0
                else:
                    if i >= k_phase * stride:
                        tau_prev = None if k_seq == 0 or tau_count == 0 else tau_sum / tau_count
                        if phase == SETTLE:
                            refs = (hold_refs, hold_zero, hold_zero)
                        else:
                            sl = slice(i, i + stride * (N + 1), stride)
                            refs = (Q[sl], QD[sl], QDD[sl])
                        feedforward.publish(
                            Sample(k_seq, state.time, q, qd, tau_prev, *refs, reset=k_seq == 0)
                        )
                        s = buf.s
                        s["k"][k_seq], s["cycle"][k_seq], s["t"][k_seq] = k_seq, c, state.time
                        s["phase"][k_seq], s["publish_wall"][k_seq] = phase, time.perf_counter()
                        buf.m = k_seq + 1
                        k_seq += 1
                        k_phase += 1
                        tau_sum, tau_count = zeros.copy(), 0
                    res = feedforward.poll()
                    if res is not None:
                        _record_result(buf, res)
                        if not np.all(np.isfinite(res.tau)):
                            reason = "non-finite feed-forward from the policy"
                            break
                        tau_mpc, ff_t = res.tau, res.t
                    # Before the first result the age counts from the start of the settle.
                    age = state.time - (ff_t if tau_mpc is not None else settle_t0)
                    scale = watchdog.scale(age) if tau_mpc is not None else 0.0
                    if watchdog.expired(age):
                        reason = _watchdog_reason(age, config.safety, feedforward.error)
                        break
                # --- the law, the guards, the command
                g = nominal.gravity(q)
                ff = g if tau_mpc is None or scale == 0.0 else g + scale * (tau_mpc - g)
                tau = hardware_torque(
                    ff,
                    q,
                    qd,
                    q_r,
                    qd_r,
                    kp_a + w * (kp - kp_a),
                    kd_a + w * (kd - kd_a),
                    g if robot.gravity_compensated else None,
                )
                why = guard.check(q, qd, q_r)
                if why is not None:
                    reason = why
                    break
                shaped = robot.command(JointCommand(tau, q_r, qd_r, q, qd))
                tau_sum += shaped.tau + g if robot.gravity_compensated else shaped.tau
                tau_count += 1
                # --- log
                b = buf.c
                b["t_robot"][c], b["wall"][c], b["phase"][c] = state.time, wall, phase
                b["q"][c], b["qd"][c], b["q_ref"][c], b["qd_ref"][c] = q, qd, q_r, qd_r
                b["qdd_ref"][c] = QDD[i] if phase == TRACK else zeros
                b["tau_cmd"][c], b["tau_law"][c], b["g_nom"][c] = shaped.tau, tau, g
                b["tau_mpc"][c] = tau_mpc if tau_mpc is not None else np.nan
                b["ff_scale"][c], b["ff_age"][c] = scale, age
                b["clamped"][c], b["rate_limited"][c] = shaped.clamped, shaped.rate_limited
                b["compute_us"][c] = (time.perf_counter() - wall) * 1e6
                buf.n = c = c + 1
                state = robot.wait_cycle()
        except Exception as exc:
            error = exc
            reason = f"error: {type(exc).__name__}: {exc}"
        finally:
            try:
                robot.stop()
            except Exception as exc:
                if error is None:
                    error = exc
                    reason = reason or f"error while stopping: {exc}"
    cycles, samples, statuses = buf.trimmed()
    # Time from the start of tracking (negative before it); from the first cycle if it never
    # started.
    t_robot = cycles["t_robot"]
    t0 = track_t0 if np.isfinite(track_t0) else (t_robot[0] if t_robot.size else 0.0)
    cycles["t"] = t_robot - t0
    samples["t"] = samples["t"] - t0
    return LoopResult(
        cycles=cycles,
        samples=samples,
        statuses=statuses,
        stop_reason=reason,
        completed=completed,
        error=error,
        reference=np.stack([Q, QD, QDD], axis=1),
        period=P,
        mpc_stride=stride,
        missed_ticks=int(getattr(robot, "missed_ticks", 0)),
    )


def _watchdog_reason(age: float, safety: SafetyConfig, worker_error: str | None) -> str:
    msg = (
        f"watchdog: feed-forward {age * 1e3:.0f} ms old (fades after "
        f"{safety.stale_after * 1e3:.0f} ms, stops after "
        f"{(safety.stale_after + safety.decay_time) * 1e3:.0f} ms)"
    )
    if worker_error:
        msg += f"; the policy failed: {worker_error.strip().splitlines()[-1]}"
    return msg


def _record_result(buf: _Buffers, r: FFResult) -> None:
    k = r.k
    if not 0 <= k < buf.s["k"].size:
        return
    s = buf.s
    s["arrival_wall"][k] = time.perf_counter()
    s["done_wall"][k] = r.done_wall
    s["total_ms"][k], s["model_ms"][k] = r.total_ms, r.model_ms
    s["fallback"][k], s["iterations"][k] = r.fallback, r.iterations
    s["tau"][k], s["tau_pred_prev"][k] = r.tau, r.tau_pred_prev
    buf.statuses[k] = r.status


def initial_state(robot: Robot) -> RobotState:
    """The state read without commanding (the ``--dry-run`` path)."""
    return robot.read_state()
