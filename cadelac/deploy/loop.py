"""The 1 kHz deploy loop: approach, settle, track, stop.

One torque-control session runs four phases, each cycle computing the paper's law
(:func:`~cadelac.policies.law.hardware_torque`) with the robot frame's feed-forward faded by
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

In the code, phases 1-3 are the small classes :class:`_Approach`, :class:`_Settle` and
:class:`_Track` (each: its length in cycles, its target at cycle ``i``, its MPC horizon),
run in order by :class:`_Session`, whose cycle is: phase and index from the robot clock,
target, feed-forward, law + guards + command, log. Phase 4 is the ``finally`` of
:func:`run_loop`. Any reason to stop raises :class:`_Stop` with the stop reason.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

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


class _Target(NamedTuple):
    """What a phase asks of the law at one cycle."""

    q: np.ndarray  # reference position [rad], (nq,)
    qd: np.ndarray  # reference velocity [rad/s], (nq,)
    qdd: np.ndarray  # reference acceleration [rad/s²], (nq,) (logged; zero outside track)
    w: float  # gain blend: 0 the approach gains, 1 the tracking gains


_Horizon = tuple[np.ndarray, np.ndarray, np.ndarray]
"""q, qd, qdd references at the MPC nodes ``t + i mpc_dt``, i = 0..N, each (N + 1, nq)."""


class _Approach:
    """Phase 1: a minimum-jerk move from the arm's pose to the reference's start.

    ``T = max(T_min, 1.875 max|Δq| / v_max)`` [s] (1.875 is the peak of the minimum-jerk
    velocity profile, so no joint exceeds ``v_max``), stiff approach gains (``w = 0``), no MPC.
    The phase lasts until cycle ``n - 1`` of the ``n = ceil(T / P) + 1`` samples of the move.
    """

    index = APPROACH
    feedforward = False

    def __init__(self, q_from: np.ndarray, q_to: np.ndarray, config: LoopConfig, P: float) -> None:
        dq = q_to - q_from
        T = max(config.approach_min_time, 1.875 * float(np.max(np.abs(dq))) / config.approach_speed)
        self.n_samples = int(np.ceil(T / P)) + 1
        self.cycles = self.n_samples - 1
        self._q, self._qd, _ = MinJerkSegments([(0.0, T, q_from.copy(), q_to.copy())]).evaluate(
            np.arange(self.n_samples) * P
        )
        self._zeros = np.zeros(q_from.size)

    def target(self, i: int) -> _Target:
        j = min(i, self.n_samples - 1)
        return _Target(self._q[j], self._qd[j], self._zeros, 0.0)

    def begin_cycle(self, i: int) -> None:
        return None

    def horizon(self, i: int) -> _Horizon:
        raise AssertionError("the approach runs without the MPC")


class _Settle:
    """Phase 2: hold the start pose with the MPC running, while the policy's history fills.

    The gains blend linearly from the approach gains to the tracking gains over the
    ``cycles`` of the phase (``w = i / cycles``); the MPC sees a resting reference.
    """

    index = SETTLE
    feedforward = True

    def __init__(self, q_hold: np.ndarray, cycles: int, N: int) -> None:
        nq = q_hold.size
        self.cycles = cycles
        self._q, self._zeros = q_hold.copy(), np.zeros(nq)
        zero = np.zeros((N + 1, nq))  # one array for qd and qdd, as the policy always got
        self._horizon = (np.tile(q_hold, (N + 1, 1)), zero, zero)

    def target(self, i: int) -> _Target:
        return _Target(self._q, self._zeros, self._zeros, i / self.cycles if self.cycles else 1.0)

    def begin_cycle(self, i: int) -> None:
        return None

    def horizon(self, i: int) -> _Horizon:
        return self._horizon


class _Track:
    """Phase 3: the reference on the 1 kHz grid, tracking gains, its payload events fired.

    The MPC samples the reference every ``stride`` cycles (``mpc_dt``) at its ``N + 1`` nodes.
    """

    index = TRACK
    feedforward = True

    def __init__(
        self,
        grid: tuple[np.ndarray, np.ndarray, np.ndarray],
        cycles: int,
        stride: int,
        N: int,
        events: list[Any],
        on_payload: Callable[[Payload], None] | None,
        P: float,
    ) -> None:
        self._Q, self._QD, self._QDD = grid
        self.cycles, self._stride, self._N, self._P = cycles, stride, N, P
        self._events = sorted(events, key=lambda e: e.time)
        self._on_payload = on_payload

    def target(self, i: int) -> _Target:
        return _Target(self._Q[i], self._QD[i], self._QDD[i], 1.0)

    def begin_cycle(self, i: int) -> None:
        while self._events and self._events[0].time <= i * self._P + 1e-9:
            ev = self._events.pop(0)
            if self._on_payload is not None:
                self._on_payload(ev.payload)

    def horizon(self, i: int) -> _Horizon:
        sl = slice(i, i + self._stride * (self._N + 1), self._stride)
        return self._Q[sl], self._QD[sl], self._QDD[sl]


_Phase = _Approach | _Settle | _Track


class _Stop(Exception):
    """Ends the cycle loop: ``reason`` is the stop reason of the result."""

    def __init__(self, reason: str, completed: bool = False) -> None:
        super().__init__(reason)
        self.reason, self.completed = reason, completed


class _Session:
    """One torque-control session: the phases in order, and the state the cycles share.

    Each cycle (:meth:`cycle`) finds the phase and its cycle index ``i`` from the robot's
    clock (:meth:`_phase_cycle`), asks the phase for its target, runs the feed-forward
    (:meth:`_feedforward`), the law and the guards (:meth:`_command`) and logs the cycle.
    A reason to stop raises :class:`_Stop`.
    """

    def __init__(
        self,
        robot: Robot,
        feedforward: FeedForward,
        nominal: NominalModel,
        config: LoopConfig,
        phases: tuple[_Approach, _Settle, _Track],
        buf: _Buffers,
        stride: int,
        n_max: int,
        interrupt: _Interrupt,
    ) -> None:
        self.robot, self.ff, self.nominal, self.config = robot, feedforward, nominal, config
        self.phases, self.buf, self.stride, self.n_max = phases, buf, stride, n_max
        self.interrupt = interrupt
        self.P = robot.period
        self.guard = StateGuard(SafetyLimits.for_robot(nominal.spec, config.safety))
        self.watchdog = Watchdog(config.safety.stale_after, config.safety.decay_time)
        self.kp, self.kd = np.asarray(config.kp, dtype=float), np.asarray(config.kd, dtype=float)
        self.kp_a = np.asarray(config.approach_kp, float)
        self.kd_a = np.asarray(config.approach_kd, float)
        self.zeros = np.zeros(nominal.nq)
        self.p = 0  # position of the current phase in `phases`
        self.phase_t0 = np.inf  # robot time at which the current phase began [s]
        self.settle_t0 = self.track_t0 = np.inf
        self.k_seq = 0  # samples published so far (the policy's step index)
        self.k_phase = 0  # samples published in the current phase
        self.tau_mpc: np.ndarray | None = None  # newest feed-forward [N·m]
        self.ff_t = -np.inf  # robot time of the sample it answers [s]
        self.tau_sum, self.tau_count = self.zeros.copy(), 0  # applied torque since the sample
        self.c = 0  # cycles logged

    # -- the cycle loop (approach, settle, track); the stop is the caller's `finally`
    def run(self, state: RobotState) -> None:
        self.phase_t0 = state.time
        while True:
            self.cycle(state)
            state = self.robot.wait_cycle()

    def cycle(self, state: RobotState) -> None:
        wall = time.perf_counter()
        if self.interrupt.flag:
            raise _Stop("interrupted (Ctrl-C)")
        if self.c >= self.n_max:
            raise _Stop("cycle budget exhausted")
        q, qd = state.q, state.qd
        phase, i = self._phase_cycle(state.time)
        phase.begin_cycle(i)
        target = phase.target(i)
        age, scale = self._feedforward(phase, i, state) if phase.feedforward else (np.inf, 0.0)
        g, tau, shaped = self._command(state, target, scale)
        b, c = self.buf.c, self.c
        b["t_robot"][c], b["wall"][c], b["phase"][c] = state.time, wall, phase.index
        b["q"][c], b["qd"][c], b["q_ref"][c], b["qd_ref"][c] = q, qd, target.q, target.qd
        b["qdd_ref"][c] = target.qdd
        b["tau_cmd"][c], b["tau_law"][c], b["g_nom"][c] = shaped.tau, tau, g
        b["tau_mpc"][c] = self.tau_mpc if self.tau_mpc is not None else np.nan
        b["ff_scale"][c], b["ff_age"][c] = scale, age
        b["clamped"][c], b["rate_limited"][c] = shaped.clamped, shaped.rate_limited
        b["compute_us"][c] = (time.perf_counter() - wall) * 1e6
        self.buf.n = self.c = c + 1

    def _phase_cycle(self, t: float) -> tuple[_Phase, int]:
        """The current phase and the cycle's index in it at robot time ``t`` [s].

        A phase that is over hands over to the next one at ``t`` (several in one cycle when
        a phase has no cycles); the end of the track completes the session.
        """
        while True:
            phase = self.phases[self.p]
            i = round((t - self.phase_t0) / self.P)
            if i < phase.cycles:
                return phase, i
            if self.p == len(self.phases) - 1:
                raise _Stop("completed", completed=True)
            self.p += 1
            self.phase_t0, self.k_phase = t, 0
            if self.phases[self.p].index == SETTLE:
                self.settle_t0 = t
            else:
                self.track_t0 = t

    def _feedforward(self, phase: _Phase, i: int, state: RobotState) -> tuple[float, float]:
        """Publish a sample every ``stride`` cycles, take the newest result; return the
        feed-forward's age [s] and its watchdog scale."""
        if i >= self.k_phase * self.stride:
            k = self.k_seq
            tau_prev = None if k == 0 or self.tau_count == 0 else self.tau_sum / self.tau_count
            refs = phase.horizon(i)
            self.ff.publish(Sample(k, state.time, state.q, state.qd, tau_prev, *refs, reset=k == 0))
            s = self.buf.s
            s["k"][k], s["cycle"][k], s["t"][k] = k, self.c, state.time
            s["phase"][k], s["publish_wall"][k] = phase.index, time.perf_counter()
            self.buf.m = k + 1
            self.k_seq += 1
            self.k_phase += 1
            self.tau_sum, self.tau_count = self.zeros.copy(), 0
        res = self.ff.poll()
        if res is not None:
            _record_result(self.buf, res)
            if not np.all(np.isfinite(res.tau)):
                raise _Stop("non-finite feed-forward from the policy")
            self.tau_mpc, self.ff_t = res.tau, res.t
        # Before the first result the age counts from the start of the settle.
        age = state.time - (self.ff_t if self.tau_mpc is not None else self.settle_t0)
        scale = self.watchdog.scale(age) if self.tau_mpc is not None else 0.0
        if self.watchdog.expired(age):
            raise _Stop(_watchdog_reason(age, self.config.safety, self.ff.error))
        return age, scale

    def _command(
        self, state: RobotState, target: _Target, scale: float
    ) -> tuple[np.ndarray, np.ndarray, Any]:
        """The law with the faded feed-forward, the state guard, the shaped command sent."""
        q, qd, robot = state.q, state.qd, self.robot
        g = self.nominal.gravity(q)
        mpc = self.tau_mpc
        ff = g if mpc is None or scale == 0.0 else g + scale * (mpc - g)
        w = target.w
        tau = hardware_torque(
            ff,
            q,
            qd,
            target.q,
            target.qd,
            self.kp_a + w * (self.kp - self.kp_a),
            self.kd_a + w * (self.kd - self.kd_a),
            g if robot.gravity_compensated else None,
        )
        why = self.guard.check(q, qd, target.q)
        if why is not None:
            raise _Stop(why)
        shaped = robot.command(JointCommand(tau, target.q, target.qd, q, qd))
        # The torque in the model's convention: the robot adds g itself when it compensates.
        self.tau_sum += shaped.tau + g if robot.gravity_compensated else shaped.tau
        self.tau_count += 1
        return g, tau, shaped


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

    n_track = round(reference.duration / P)
    grid = np.arange(n_track + stride * (N + 1) + 1) * P
    Q, QD, QDD = reference.evaluate(grid)
    n_settle = round(config.settle_time / P)

    interrupt = _Interrupt()
    approach = _Approach(robot.read_state().q, Q[0], config, P)
    phases = (
        approach,
        _Settle(Q[0], n_settle, N),
        _Track((Q, QD, QDD), n_track, stride, N, list(reference.events), on_payload, P),
    )
    # Room for a robot clock that runs slower than the loop (a simulator behind real time).
    n_max = 2 * (approach.n_samples + n_settle + n_track) + 2000
    buf = _Buffers(n_max, n_max // stride + 10, nq)
    session = _Session(robot, feedforward, nominal, config, phases, buf, stride, n_max, interrupt)

    reason, completed, error = "", False, None
    with interrupt.installed():
        try:
            session.run(robot.start_control())
        except _Stop as stop:
            reason, completed = stop.reason, stop.completed
        except Exception as exc:
            error = exc
            reason = f"error: {type(exc).__name__}: {exc}"
        finally:
            # Phase 4, stop: the backend's controlled stop (damping to rest), whatever ended
            # the session.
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
    track_t0 = session.track_t0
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
