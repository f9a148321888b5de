"""The MPC feed-forward, computed beside the 1 kHz loop so that no solve can block it.

The loop :meth:`~FeedForward.publish` es a :class:`Sample` (state, previous torque and the
reference over the horizon) at every MPC instant (50 Hz) and :meth:`~FeedForward.poll` s the
newest :class:`FFResult` each cycle; neither call waits. Three transports share one worker
body (:func:`_serve`):

* :class:`ProcessFeedForward` (default): the policy runs in a spawned process; samples and
  results travel through shared memory guarded by sequence counters (a seqlock), so neither
  the GIL nor a C extension that holds it (CasADi, Pinocchio) can stall the loop.
* :class:`ThreadFeedForward`: a thread in this process (light policies, tests); the GIL
  switch interval is lowered while it runs.
* :class:`InlineFeedForward`: computed synchronously in ``publish`` (lock-step, for
  simulations that do not run in real time).

Before each ``act`` at sample k the worker asks the policy for the residual it predicts at
sample k-1 with the context it used then (as the evaluation rollout does), so the deploy log
can report the residual-prediction error.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import queue
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from cadelac.errors import CadelacError, ConfigError

_STATUS_LEN = 24  # characters of the solver status carried across processes


class FeedForwardError(CadelacError):
    """The feed-forward worker could not start (policy construction or warm-up failed).

    The message is one line (what failed); ``details`` holds the worker's traceback, if any.
    """

    def __init__(self, message: str, details: str | None = None) -> None:
        super().__init__(message)
        self.details = details


def _summary(exc: BaseException) -> str:
    """One line for a failure: a user error's own message, else ``Type: message``."""
    text = str(exc).strip()
    first = text.splitlines()[0] if text else ""
    if isinstance(exc, CadelacError) and first:
        return first
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


@dataclass(frozen=True)
class PolicySpec:
    """Everything needed to build the policy in another process (picklable).

    Attributes:
        name: registered policy (``"cadelac"``, ``"nominal"``, ``"lqr"``, ...).
        robot: registry name of the arm whose nominal model the policy uses.
        dt: MPC period [s].
        horizon: MPC horizon N (nodes ``t + i dt``, i = 0..N).
        run_dir: trained run directory (learned policies).
        options: policy options.
        factory: ``"module:callable"`` building the policy from a ``PolicyContext`` instead
            of the registry (test doubles, out-of-tree policies).
        world: the nominal model's world (``"realistic"``: with the arm's rotor inertia).
    """

    name: str
    robot: str
    dt: float = 0.02
    horizon: int = 12
    run_dir: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    factory: str | None = None
    world: str = "realistic"


def build_policy(spec: PolicySpec) -> Any:
    """The policy of ``spec``: from the registry, or from ``spec.factory``."""
    from cadelac.policies import PolicyContext, make_policy
    from cadelac.robot import NominalModel, get_robot

    nominal = NominalModel.for_world(get_robot(spec.robot), spec.world)
    ctx = PolicyContext(
        nominal=nominal,
        dt=spec.dt,
        horizon=spec.horizon,
        run_dir=Path(spec.run_dir) if spec.run_dir else None,
        options=dict(spec.options),
    )
    if spec.factory:
        module, _, attr = spec.factory.partition(":")
        if not attr:
            raise ConfigError(f"policy factory must be 'module:callable', got {spec.factory!r}")
        return getattr(importlib.import_module(module), attr)(ctx)
    return make_policy(spec.name, ctx)


class Sample(NamedTuple):
    """What the loop hands the MPC at sample k."""

    k: int
    t: float  # robot time of the state [s]
    q: np.ndarray  # (nq,) [rad]
    qd: np.ndarray  # (nq,) [rad/s]
    tau_prev: np.ndarray | None  # mean total torque over the previous period [N·m]
    q_ref: np.ndarray  # (N+1, nq) at t + i dt
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    reset: bool = False  # call policy.reset(q, qd) first


class FFResult(NamedTuple):
    """The MPC's answer to sample k."""

    k: int
    t: float  # robot time of the state it was computed from [s]
    tau: np.ndarray  # (nq,) feed-forward [N·m], gravity included
    total_ms: float
    model_ms: float
    status: str
    fallback: bool
    iterations: int
    tau_pred_prev: np.ndarray  # residual predicted at sample k-1 [N·m] (zeros at a reset)
    done_wall: float  # time.perf_counter() when it was ready (system-wide monotonic clock)


class FeedForward(Protocol):
    """A non-blocking source of MPC feed-forward torques."""

    def start(self, q0: np.ndarray, timeout: float = 600.0) -> None:
        """Build the policy and warm it up at rest at ``q0``; raise FeedForwardError."""
        ...

    def publish(self, sample: Sample) -> None: ...

    def poll(self) -> FFResult | None:
        """The newest result not returned before, else None."""
        ...

    @property
    def error(self) -> str | None:
        """The worker's failure (traceback text) once it has died."""
        ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- the worker body


class _Worker:
    """Turns samples into results with one policy instance (any transport)."""

    def __init__(self, policy: Any, nq: int) -> None:
        self.policy = policy
        self.nq = nq
        self._prev: Sample | None = None

    def warm_up(self, q0: np.ndarray, horizon: int) -> None:
        """Act at rest at ``q0`` until every code path of the steady state has run once.

        A learned policy's first steps differ from its steady state: the context encoder
        runs first when the history holds a residual (torch initialises its kernels then,
        a fraction of a second), and CaDeLaC solves with its residual MPC only once the
        history is full (:class:`~cadelac.policies.cadelac.CaDeLaCPolicy`). Warming up with
        one step would leave both for the first real samples, which the loop's watchdog then
        stopped. So
        the policy is stepped :attr:`~cadelac.policies.Policy.warmup_steps` times (CaDeLaC:
        ``n_history + 2``; the others, and a factory's object without the attribute: once),
        fed back its own torque, asking for its predicted residual after each step when it
        takes more than one. Then it is reset.
        """
        z = np.zeros((horizon + 1, self.nq))
        qr = np.tile(q0, (horizon + 1, 1))
        rest = np.zeros(self.nq)
        steps = max(1, int(getattr(self.policy, "warmup_steps", 1)))
        self.policy.reset(q0, rest)
        tau: np.ndarray | None = None
        for _ in range(steps):
            step = self.policy.act(q0, rest, qr, z, z, tau)
            tau = np.asarray(step.tau, dtype=float)
            if steps > 1:
                self.policy.predicted_residual(q0, rest, rest)
        self.policy.reset(q0, rest)
        self._prev = None

    def __call__(self, s: Sample) -> FFResult:
        if s.reset:
            self.policy.reset(s.q, s.qd)
            self._prev = None
        pred = np.zeros(self.nq)
        p = self._prev
        if p is not None and s.t > p.t:
            qdd_prev = (s.qd - p.qd) / (s.t - p.t)
            pred = np.asarray(self.policy.predicted_residual(p.q, p.qd, qdd_prev), dtype=float)
        step = self.policy.act(s.q, s.qd, s.q_ref, s.qd_ref, s.qdd_ref, s.tau_prev)
        self._prev = s
        return FFResult(
            k=s.k,
            t=s.t,
            tau=np.asarray(step.tau, dtype=float).copy(),
            total_ms=float(step.total_ms),
            model_ms=float(step.model_ms),
            status=str(step.status),
            fallback=bool(step.fallback),
            iterations=int(step.iterations),
            tau_pred_prev=pred,
            done_wall=time.perf_counter(),
        )


# --------------------------------------------------------------------------- seqlock buffers


class _SampleCodec:
    """Flat float64 layout of a Sample: [k, t, reset, has_prev, q, qd, tau_prev, refs...]."""

    def __init__(self, nq: int, horizon: int) -> None:
        self.nq, self.n = nq, horizon + 1
        self.size = 4 + 3 * nq + 3 * self.n * nq

    def encode(self, s: Sample, out: np.ndarray) -> None:
        nq, n = self.nq, self.n
        out[0], out[1], out[2] = s.k, s.t, float(s.reset)
        out[3] = 0.0 if s.tau_prev is None else 1.0
        o = 4
        out[o : o + nq] = s.q
        out[o + nq : o + 2 * nq] = s.qd
        out[o + 2 * nq : o + 3 * nq] = 0.0 if s.tau_prev is None else s.tau_prev
        o += 3 * nq
        for arr in (s.q_ref, s.qd_ref, s.qdd_ref):
            out[o : o + n * nq] = np.asarray(arr).reshape(-1)
            o += n * nq

    def decode(self, b: np.ndarray) -> Sample:
        nq, n = self.nq, self.n
        o = 4
        q, qd, tp = b[o : o + nq], b[o + nq : o + 2 * nq], b[o + 2 * nq : o + 3 * nq]
        o += 3 * nq
        refs = [b[o + i * n * nq : o + (i + 1) * n * nq].reshape(n, nq) for i in range(3)]
        return Sample(
            k=int(b[0]),
            t=float(b[1]),
            q=q.copy(),
            qd=qd.copy(),
            tau_prev=tp.copy() if b[3] > 0.5 else None,
            q_ref=refs[0].copy(),
            qd_ref=refs[1].copy(),
            qdd_ref=refs[2].copy(),
            reset=bool(b[2] > 0.5),
        )


class _ResultCodec:
    """[k, t, total_ms, model_ms, fallback, iterations, done_wall, status chars, tau, pred]."""

    def __init__(self, nq: int) -> None:
        self.nq = nq
        self.size = 7 + _STATUS_LEN + 2 * nq

    def encode(self, r: FFResult, out: np.ndarray) -> None:
        out[:7] = (r.k, r.t, r.total_ms, r.model_ms, float(r.fallback), r.iterations, r.done_wall)
        chars = np.zeros(_STATUS_LEN)
        raw = r.status.encode("ascii", "replace")[:_STATUS_LEN]
        chars[: len(raw)] = list(raw)
        out[7 : 7 + _STATUS_LEN] = chars
        o = 7 + _STATUS_LEN
        out[o : o + self.nq] = r.tau
        out[o + self.nq : o + 2 * self.nq] = r.tau_pred_prev

    def decode(self, b: np.ndarray) -> FFResult:
        o = 7 + _STATUS_LEN
        status = bytes(int(c) for c in b[7:o] if c > 0).decode("ascii", "replace")
        return FFResult(
            k=int(b[0]),
            t=float(b[1]),
            tau=b[o : o + self.nq].copy(),
            total_ms=float(b[2]),
            model_ms=float(b[3]),
            status=status,
            fallback=bool(b[4] > 0.5),
            iterations=int(b[5]),
            tau_pred_prev=b[o + self.nq : o + 2 * self.nq].copy(),
            done_wall=float(b[6]),
        )


class _SeqLock:
    """Single-writer slot: ``buf[0]`` is a counter, odd while a write is in progress."""

    def __init__(self, buf: np.ndarray) -> None:
        self.buf = buf

    def write(self, fill: Any) -> None:
        self.buf[0] += 1.0
        fill(self.buf[1:])
        self.buf[0] += 1.0

    def read(self, last_seq: float, tries: int = 4) -> tuple[float, np.ndarray] | None:
        """(seq, copy of the body) when newer than ``last_seq`` and consistent, else None."""
        for _ in range(tries):
            s1 = float(self.buf[0])
            if s1 == last_seq:
                return None
            if int(s1) % 2:
                continue
            body = self.buf[1:].copy()
            if float(self.buf[0]) == s1:
                return s1, body
        return None


def _serve(
    spec: PolicySpec | None,
    policy: Any,
    nq: int,
    q0: np.ndarray,
    inbox: np.ndarray,
    outbox: np.ndarray,
    wake: Any,
    stop: Any,
    status_q: Any,
    parent_pid: int | None,
    configure: Any = None,
) -> None:
    """Worker main loop (thread or process): build, warm up, then answer samples.

    ``configure()`` runs after the policy is built, before the warm-up (the process
    transport sets torch's threads there).
    """
    try:
        if policy is None:
            assert spec is not None
            policy = build_policy(spec)
        if configure is not None:
            configure()
        horizon = spec.horizon if spec is not None else _horizon_of(inbox, nq)
        worker = _Worker(policy, nq)
        worker.warm_up(np.asarray(q0, dtype=float), horizon)
    except BaseException as exc:
        status_q.put(("error", (_summary(exc), traceback.format_exc())))
        return
    status_q.put(("ready", None))
    scodec, rcodec = _SampleCodec(nq, horizon), _ResultCodec(nq)
    sin, sout = _SeqLock(inbox), _SeqLock(outbox)
    last = 0.0
    try:
        while not stop.is_set():
            if not wake.wait(0.05):
                if parent_pid is not None and os.getppid() != parent_pid:
                    return  # orphaned: the loop's process is gone
                continue
            wake.clear()
            got = sin.read(last)
            if got is None:
                continue
            last, body = got
            result = worker(scodec.decode(body))
            sout.write(lambda out, r=result: rcodec.encode(r, out))
    except BaseException as exc:
        status_q.put(("error", (_summary(exc), traceback.format_exc())))


def _horizon_of(inbox: np.ndarray, nq: int) -> int:
    # size - 1 (seq) = 4 + 3 nq + 3 (N+1) nq
    return (inbox.size - 1 - 4 - 3 * nq) // (3 * nq) - 1


class _SharedFeedForward:
    """Common part of the thread and process transports."""

    def __init__(self, nq: int, horizon: int, name: str = "") -> None:
        self.nq, self.horizon = nq, horizon
        self._label = f"the policy {name!r}" if name else "the policy"
        self._scodec, self._rcodec = _SampleCodec(nq, horizon), _ResultCodec(nq)
        self._last_result_seq = 0.0
        self._error: str | None = None
        self._started = False
        self._wake: Any = None
        self._stop: Any = None

    def _bind(self, inbox: np.ndarray, outbox: np.ndarray) -> None:
        self._in, self._out = _SeqLock(inbox), _SeqLock(outbox)

    def _wait_ready(self, status_q: Any, timeout: float, alive: Any, how: Any = None) -> None:
        """Block until the worker reports ready; ``how()`` says how a dead worker ended."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                kind, msg = status_q.get(timeout=0.1)
                break
            except queue.Empty:
                if not alive():
                    # Its last report may have arrived just before it exited.
                    try:
                        kind, msg = status_q.get(timeout=0.5)
                        break
                    except queue.Empty:
                        pass
                    end = f" ({how()})" if how is not None else ""
                    raise FeedForwardError(
                        f"the feed-forward worker died while starting{end}"
                    ) from None
                if time.monotonic() > deadline:
                    raise FeedForwardError(
                        f"the feed-forward worker was not ready within {timeout:.0f} s"
                    ) from None
        if kind != "ready":
            line, tb = msg
            self._error = tb
            raise FeedForwardError(f"{self._label} failed to start: {line}", tb)
        self._status_q = status_q
        self._started = True

    def publish(self, sample: Sample) -> None:
        self._in.write(lambda out: self._scodec.encode(sample, out))
        self._wake.set()

    def poll(self) -> FFResult | None:
        got = self._out.read(self._last_result_seq)
        if got is None:
            return None
        self._last_result_seq = got[0]
        return self._rcodec.decode(got[1])

    @property
    def error(self) -> str | None:
        if self._error is None and self._started:
            try:
                kind, msg = self._status_q.get_nowait()
                if kind == "error":
                    self._error = msg[1]
            except queue.Empty:
                pass
        return self._error


class ProcessFeedForward(_SharedFeedForward):
    """The policy in a spawned process, talking through shared memory."""

    def __init__(self, spec: PolicySpec, nq: int) -> None:
        super().__init__(nq, spec.horizon, spec.name)
        self.spec = spec
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None

    def start(self, q0: np.ndarray, timeout: float = 600.0) -> None:
        ctx = self._ctx
        raw_in = ctx.RawArray("d", 1 + self._scodec.size)
        raw_out = ctx.RawArray("d", 1 + self._rcodec.size)
        self._raw = (raw_in, raw_out)
        self._wake, self._stop = ctx.Event(), ctx.Event()
        status_q = ctx.Queue()
        self._proc = ctx.Process(
            target=_process_main,
            args=(
                self.spec,
                self.nq,
                np.asarray(q0, dtype=float),
                raw_in,
                raw_out,
                self._wake,
                self._stop,
                status_q,
                os.getpid(),
            ),
            name="cadelac-mpc",
            daemon=True,
        )
        self._proc.start()
        self._bind(np.frombuffer(raw_in, dtype=np.float64), np.frombuffer(raw_out, np.float64))
        try:
            self._wait_ready(status_q, timeout, self._proc.is_alive, self._exit_text)
        except BaseException:
            self.close()
            raise

    def _exit_text(self) -> str:
        code = None if self._proc is None else self._proc.exitcode
        if code is None:
            return "no exit status"
        return f"killed by signal {-code}" if code < 0 else f"exit code {code}"

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def close(self) -> None:
        if self._proc is None:
            return
        self._stop.set()
        self._wake.set()
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._proc = None


def _single_threaded_torch() -> None:
    """One intra-op thread for torch in the MPC process.

    A context encoder evaluates one window (batch 1), which one thread does in well under a
    millisecond, while torch's default OpenMP pool (one thread per core) spin-waits against
    the 1 kHz loop and the robot's own processes: on a small machine that makes the MPC
    step's time erratic, with outliers long enough for the watchdog to stop the arm. Set
    ``CADELAC_MPC_TORCH_THREADS`` to change it.
    """
    try:
        n = max(1, int(os.environ.get("CADELAC_MPC_TORCH_THREADS", "1")))
    except ValueError:
        n = 1
    # Called once the policy is built: OMP_NUM_THREADS would not do, libgomp (loaded by
    # scipy before torch) has read the environment already. A policy without torch never
    # pays for importing it here.
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)


def _process_main(
    spec: PolicySpec,
    nq: int,
    q0: np.ndarray,
    raw_in: Any,
    raw_out: Any,
    wake: Any,
    stop: Any,
    status_q: Any,
    parent_pid: int,
) -> None:
    inbox = np.frombuffer(raw_in, dtype=np.float64)
    outbox = np.frombuffer(raw_out, dtype=np.float64)
    _serve(
        spec, None, nq, q0, inbox, outbox, wake, stop, status_q, parent_pid, _single_threaded_torch
    )


class ThreadFeedForward(_SharedFeedForward):
    """The policy in a thread of this process.

    Args:
        spec: built in the thread (``policy`` None), or only used for the horizon.
        policy: an already built policy object.
        switch_interval: GIL switch interval while running [s] (Python's default is 5 ms,
            which would let a busy policy thread hold the loop for several cycles).
    """

    def __init__(
        self,
        spec: PolicySpec,
        nq: int,
        policy: Any = None,
        switch_interval: float = 2e-4,
    ) -> None:
        super().__init__(nq, spec.horizon, spec.name)
        self.spec = spec
        self._policy = policy
        self._switch = switch_interval
        self._thread: threading.Thread | None = None

    def start(self, q0: np.ndarray, timeout: float = 600.0) -> None:
        inbox = np.zeros(1 + self._scodec.size)
        outbox = np.zeros(1 + self._rcodec.size)
        self._bind(inbox, outbox)
        self._wake, self._stop = threading.Event(), threading.Event()
        status_q: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(self._switch)
        self._thread = threading.Thread(
            target=_serve,
            args=(
                None if self._policy is not None else self.spec,
                self._policy,
                self.nq,
                np.asarray(q0, dtype=float),
                inbox,
                outbox,
                self._wake,
                self._stop,
                status_q,
                None,
            ),
            name="cadelac-mpc",
            daemon=True,
        )
        self._thread.start()
        thread = self._thread
        try:
            self._wait_ready(status_q, timeout, thread.is_alive)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=1.0)  # a hung policy stays behind (daemon thread)
        self._thread = None
        sys.setswitchinterval(self._old_switch)


class InlineFeedForward:
    """Lock-step: ``publish`` computes the result at once (non-real-time simulations)."""

    def __init__(self, spec: PolicySpec, nq: int, policy: Any = None) -> None:
        self.spec, self.nq = spec, nq
        self._policy = policy
        self._pending: FFResult | None = None
        self._error: str | None = None

    def start(self, q0: np.ndarray, timeout: float = 600.0) -> None:
        try:
            policy = self._policy if self._policy is not None else build_policy(self.spec)
            self._worker = _Worker(policy, self.nq)
            self._worker.warm_up(np.asarray(q0, dtype=float), self.spec.horizon)
        except Exception as exc:
            self._error = traceback.format_exc()
            raise FeedForwardError(
                f"the policy {self.spec.name!r} failed to start: {_summary(exc)}", self._error
            ) from None

    def publish(self, sample: Sample) -> None:
        self._pending = self._worker(sample)

    def poll(self) -> FFResult | None:
        r, self._pending = self._pending, None
        return r

    @property
    def error(self) -> str | None:
        return self._error

    def close(self) -> None:
        pass


def make_feedforward(
    mode: str, spec: PolicySpec, nq: int, policy: Any = None
) -> ThreadFeedForward | ProcessFeedForward | InlineFeedForward:
    """``"process"`` (default for robots), ``"thread"`` or ``"inline"``."""
    if mode == "process":
        if policy is not None:
            raise ConfigError("a process feed-forward builds its policy from the spec")
        return ProcessFeedForward(spec, nq)
    if mode == "thread":
        return ThreadFeedForward(spec, nq, policy)
    if mode == "inline":
        return InlineFeedForward(spec, nq, policy)
    raise ConfigError(f"feed-forward mode must be process, thread or inline, got {mode!r}")
