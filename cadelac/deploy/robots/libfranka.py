"""``--robot pylibfranka://HOST``: Franka's official Python bindings (FR3, system >= 5.9).

The 1 kHz cycle is libfranka's ``ActiveControl``: ``readOnce()`` blocks until the robot's
next state packet and ``writeOnce(Torques)`` answers it. The robot adds gravity compensation
to the commanded torque; its own rate limiter and reflexes stay active behind ours.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cadelac.deploy.robots.base import JointCommand, Robot, RobotError, RobotState
from cadelac.deploy.safety import SafetyConfig
from cadelac.robot.spec import RobotSpec


def _state(s: Any) -> RobotState:
    return RobotState(
        np.asarray(s.q, dtype=float),
        np.asarray(s.dq, dtype=float),
        float(s.time.to_sec()),
        np.asarray(s.tau_J, dtype=float),
    )


class LibfrankaRobot(Robot):
    """pylibfranka torque control.

    Args:
        host: robot (FCI) address.
        enforce_realtime: refuse to run without a real-time kernel (libfranka's kEnforce);
            off by default so simulators and non-RT workstations work.
    """

    backend = "pylibfranka"

    def __init__(
        self,
        spec: RobotSpec,
        safety: SafetyConfig | None = None,
        *,
        host: str,
        enforce_realtime: bool = False,
    ) -> None:
        super().__init__(spec, safety)
        self.address = host
        self.enforce_realtime = enforce_realtime
        self.missed_ticks = 0
        self._robot: Any = None
        self._ctrl: Any = None
        self._last: RobotState | None = None
        self._write_due = False

    def _connect(self) -> None:
        try:
            import pylibfranka
        except ImportError as exc:
            raise RobotError(
                "the pylibfranka backend needs `pip install 'cadelac[robot]'`"
            ) from exc
        self._lib = pylibfranka
        rt = pylibfranka.RealtimeConfig
        try:
            self._robot = pylibfranka.Robot(
                self.address, rt.kEnforce if self.enforce_realtime else rt.kIgnore
            )
        except Exception as exc:
            raise RobotError(f"pylibfranka: cannot connect to {self.address}: {exc}") from exc

    def _disconnect(self) -> None:
        self._ctrl = None
        self._robot = None

    def _read_state(self) -> RobotState:
        if self._ctrl is not None and self._last is not None:
            return self._last
        return _state(self._robot.read_once())

    def _start_control(self) -> RobotState:
        try:
            self._ctrl = self._robot.start_torque_control()
            s, _ = self._ctrl.readOnce()
        except Exception as exc:
            self._ctrl = None
            raise RobotError(f"pylibfranka: cannot start torque control: {exc}") from exc
        self._last = _state(s)
        self._write_due = True
        return self._last

    def _send(self, tau: np.ndarray, cmd: JointCommand) -> None:
        if not self._write_due:
            self._wait_cycle()  # libfranka needs read, write, read, write, ...
        try:
            self._ctrl.writeOnce(self._lib.Torques(tau.tolist()))
        except Exception as exc:
            raise RobotError(f"pylibfranka: command rejected: {exc}") from exc
        self._write_due = False

    def _wait_cycle(self) -> RobotState:
        try:
            s, d = self._ctrl.readOnce()
        except Exception as exc:
            raise RobotError(f"pylibfranka: control loop failed: {exc}") from exc
        self._write_due = True
        dt = float(d.to_sec())
        if dt > 1.5 * self.period:
            self.missed_ticks += round(dt / self.period) - 1
        if s.current_errors:
            raise RobotError(f"pylibfranka: robot error: {s.current_errors}")
        self._last = _state(s)
        return self._last

    def _end_control(self) -> None:
        if self._ctrl is None:
            return
        try:
            if not self._write_due:
                self._ctrl.readOnce()
            cmd = self._lib.Torques([0.0] * self.spec.nq)
            cmd.motion_finished = True
            self._ctrl.writeOnce(cmd)
        except Exception:
            # The loop is already dead (reflex, network): libfranka has stopped the arm.
            pass
        finally:
            self._ctrl = None
            self._last = None
