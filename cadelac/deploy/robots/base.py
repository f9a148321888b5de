"""The robot interface every deploy backend implements.

A :class:`Robot` is connected (``connect``/``disconnect`` or ``with robot:``), can be read
outside control (``read_state``, the ``--dry-run`` path), and inside a torque-control session
(``start_control`` … ``stop``) is driven one 1 kHz cycle at a time: ``command`` sends a
torque, ``wait_cycle`` blocks until the next cycle and returns the state. Every command goes
through the base class's :class:`~cadelac.deploy.safety.TorqueShaper` (magnitude clamp and
per-cycle rate limit) before the backend sees it.

Torques are in the robot's frame: a Franka adds its own gravity compensation, so the command
is the paper's ``tau_MPC + Kp e + Kd ė - g_nom(q)`` (``gravity_compensated = True``).
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType
from typing import NamedTuple

import numpy as np

from cadelac.deploy.safety import SafetyConfig, ShapedTorque, TorqueShaper
from cadelac.errors import CadelacError, ConfigError
from cadelac.robot.spec import RobotSpec


class RobotError(CadelacError):
    """The robot refused a command, reported an error or lost the connection."""


class RobotState(NamedTuple):
    """One measurement."""

    q: np.ndarray  # (nq,) [rad]
    qd: np.ndarray  # (nq,) [rad/s]
    time: float  # robot clock [s]
    tau_measured: np.ndarray | None = None  # joint torque sensors [N·m], if any


@dataclass(frozen=True)
class JointCommand:
    """A torque command and the reference/state it was computed from.

    Impedance backends (franky) need the reference and the state to hand their own 1 kHz
    joint-impedance law a feed-forward that reproduces ``tau`` exactly.
    """

    tau: np.ndarray  # (nq,) robot-frame torque [N·m]
    q_ref: np.ndarray  # (nq,) [rad]
    qd_ref: np.ndarray  # (nq,) [rad/s]
    q: np.ndarray  # (nq,) state used by the law [rad]
    qd: np.ndarray  # (nq,) [rad/s]


class Robot(ABC):
    """Base class of the deploy backends.

    Args:
        spec: the arm (limits, joint count).
        safety: clamp and rate limit (also the controlled-stop damping).

    Attributes:
        backend: short backend name for logs (``"sim"``, ``"pylibfranka"``, ...).
        address: host or ``""`` for in-process backends.
        gravity_compensated: the robot adds ``g(q)`` to every command itself.
        period: control period [s].
        realtime: the robot clock follows wall time (a real robot, a paced simulation).
    """

    backend = "base"
    gravity_compensated = True
    period = 1e-3
    realtime = True

    def __init__(self, spec: RobotSpec, safety: SafetyConfig | None = None) -> None:
        self.spec = spec
        self.safety = safety or SafetyConfig()
        if not isinstance(self.safety, SafetyConfig):
            raise ConfigError(f"safety settings must be a SafetyConfig, got {type(safety)}")
        if len(self.safety.stop_damping) < spec.nq:
            raise ConfigError(
                f"stop_damping needs {spec.nq} values, got {len(self.safety.stop_damping)}"
            )
        self.address = ""
        # The shaper checks its own limits (finite, rate within libfranka's 1 N·m per cycle).
        self.shaper = TorqueShaper(
            spec.tau_limit * self.safety.torque_fraction, self.safety.torque_rate
        )
        self._connected = False
        self._in_control = False

    # --- lifecycle -----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def in_control(self) -> bool:
        return self._in_control

    def connect(self) -> None:
        if not self._connected:
            self._connect()
            self._connected = True

    def disconnect(self) -> None:
        if self._in_control:
            with contextlib.suppress(Exception):
                self.stop()
        if self._connected:
            self._connected = False
            self._disconnect()

    def __enter__(self) -> Robot:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()

    def read_state(self) -> RobotState:
        """One measurement, outside or inside control."""
        self._require_connected()
        return self._read_state()

    def start_control(self) -> RobotState:
        """Enter torque control; returns the first state. The first command is rate-limited
        from zero (the robot's last commanded torque)."""
        self._require_connected()
        if self._in_control:
            raise RobotError("torque control is already running")
        state = self._start_control()
        self.shaper.reset(np.zeros(self.spec.nq))
        self._in_control = True
        return state

    def command(self, cmd: JointCommand) -> ShapedTorque:
        """Clamp and rate-limit ``cmd.tau``, then send it; returns what was sent."""
        if not self._in_control:
            raise RobotError("command() outside a torque-control session")
        shaped = self.shaper(cmd.tau)
        self._send(shaped.tau, cmd)
        return shaped

    def wait_cycle(self) -> RobotState:
        """Block until the next control cycle; the state measured then."""
        if not self._in_control:
            raise RobotError("wait_cycle() outside a torque-control session")
        return self._wait_cycle()

    def stop(self) -> None:
        """Bring the arm to rest (damping ``tau = -D qd``, rate-limited) and leave control."""
        if not self._in_control:
            return
        try:
            self._controlled_stop()
        finally:
            self._in_control = False
            self._end_control()

    def _controlled_stop(self) -> None:
        damping = np.asarray(self.safety.stop_damping, dtype=float)[: self.spec.nq]
        state = self._read_state()
        n = int(self.safety.stop_timeout / self.period)
        zero = np.zeros(self.spec.nq)
        for _ in range(max(n, 1)):
            tau = -damping * state.qd
            shaped = self.shaper(tau)
            self._send(shaped.tau, JointCommand(shaped.tau, state.q, zero, state.q, state.qd))
            state = self._wait_cycle()
            prev = self.shaper.previous
            at_rest = np.all(np.abs(state.qd) < self.safety.stop_velocity)
            if at_rest and prev is not None and np.all(np.abs(prev) <= self.shaper.dtau_max):
                break

    def _require_connected(self) -> None:
        if not self._connected:
            raise RobotError(f"{self.backend}: not connected")

    # --- backend hooks -------------------------------------------------------------------
    @abstractmethod
    def _connect(self) -> None: ...

    @abstractmethod
    def _disconnect(self) -> None: ...

    @abstractmethod
    def _read_state(self) -> RobotState: ...

    @abstractmethod
    def _start_control(self) -> RobotState: ...

    @abstractmethod
    def _send(self, tau: np.ndarray, cmd: JointCommand) -> None: ...

    @abstractmethod
    def _wait_cycle(self) -> RobotState: ...

    @abstractmethod
    def _end_control(self) -> None:
        """Leave torque control (the arm is at rest or the stop timed out)."""
        ...

    def describe(self) -> str:
        return f"{self.backend}{'://' + self.address if self.address else ''} ({self.spec.name})"
