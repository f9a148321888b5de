"""``--robot franky://HOST``: franky-control's C++ joint-impedance tracker.

franky runs ``tau = K (q_ref - q) + D (qd_ref - qd) + tau_ff`` at 1 kHz in C++ and takes
``set_target(q_ref, qd_ref, tau_ff)`` from Python. The tracker is built with the paper's
gains as ``K``, ``D``, with its Coriolis compensation **off** (the MPC feed-forward already
holds ``C(q, qd) qd``), no friction compensation, no joint-limit repulsion (our guard stops
first) and its per-cycle torque-rate limit ``max_delta_tau`` equal to ours. Each cycle we
send ``tau_ff = tau - K (q_ref - q) - D (qd_ref - qd)`` evaluated at the state the law used,
so franky reproduces our clamped, rate-limited command exactly at that state and refreshes
only the feedback part between our updates. The stop is franky's ``TorqueStopMotion``
(ramp to damping, then finish) in C++.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cadelac.deploy.robots.base import JointCommand, Robot, RobotError, RobotState
from cadelac.deploy.safety import SafetyConfig
from cadelac.policies.law import PAPER_KD, PAPER_KP
from cadelac.robot.spec import RobotSpec


class FrankyRobot(Robot):
    """franky joint-impedance tracking.

    Args:
        host: robot (FCI) address.
        kp, kd: the tracker's impedance (the deploy law's gains) [N·m/rad], [N·m·s/rad].
        enforce_realtime: refuse to run without a real-time kernel.
    """

    backend = "franky"

    def __init__(
        self,
        spec: RobotSpec,
        safety: SafetyConfig | None = None,
        *,
        host: str,
        kp: tuple[float, ...] = PAPER_KP,
        kd: tuple[float, ...] = PAPER_KD,
        enforce_realtime: bool = False,
    ) -> None:
        super().__init__(spec, safety)
        self.address = host
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.enforce_realtime = enforce_realtime
        self.missed_ticks = 0
        self._robot: Any = None
        self._tracker: Any = None

    def _connect(self) -> None:
        try:
            import franky
        except ImportError as exc:
            raise RobotError("the franky backend needs `pip install 'cadelac[robot]'`") from exc
        self._franky = franky
        rt = franky.RealtimeConfig
        try:
            self._robot = franky.Robot(
                self.address,
                realtime_config=rt.Enforce if self.enforce_realtime else rt.Ignore,
            )
        except Exception as exc:
            raise RobotError(f"franky: cannot connect to {self.address}: {exc}") from exc

    def _disconnect(self) -> None:
        self._tracker = None
        self._robot = None

    def _read_state(self) -> RobotState:
        s = self._robot.state
        return RobotState(
            np.asarray(s.q, dtype=float),
            np.asarray(s.dq, dtype=float),
            float(s.time.to_sec()),
            np.asarray(s.tau_J, dtype=float),
        )

    def _start_control(self) -> RobotState:
        f = self._franky
        try:
            self._tracker = f.JointImpedanceTracker(
                self._robot,
                stiffness=self.kp,
                damping=self.kd,
                compensate_coriolis=False,
                friction=None,
                max_delta_tau=self.safety.torque_rate,
                lower_joint_limits=None,
                upper_joint_limits=None,
                period=self.period,
            )
        except Exception as exc:
            raise RobotError(f"franky: cannot start the joint-impedance tracker: {exc}") from exc
        clip = np.asarray(self._tracker.motion.params.error_clip, dtype=float)
        if np.any(clip < self.safety.max_tracking_error):
            # franky would clip the error the law sees; our tracking guard must trip first.
            raise RobotError(
                f"franky error_clip {clip.min():.3f} rad is below the tracking guard "
                f"{self.safety.max_tracking_error:.3f} rad"
            )
        self._tracker.tick()
        return self._read_state()

    def _send(self, tau: np.ndarray, cmd: JointCommand) -> None:
        tau_ff = tau - self.kp * (cmd.q_ref - cmd.q) - self.kd * (cmd.qd_ref - cmd.qd)
        try:
            self._tracker.set_target(cmd.q_ref, cmd.qd_ref, tau_ff)
        except Exception as exc:
            raise RobotError(f"franky: set_target failed: {exc}") from exc

    def _wait_cycle(self) -> RobotState:
        dt = self._tracker.tick()
        if dt is None:
            raise RobotError("franky: the robot left control (reflex, error or preemption)")
        if dt > 1.5 * self.period:
            self.missed_ticks += round(dt / self.period) - 1
        return self._read_state()

    def _controlled_stop(self) -> None:
        f = self._franky
        stop = f.TorqueStopMotion(
            damping=np.asarray(self.safety.stop_damping, dtype=float),
            max_duration=self.safety.stop_timeout,
            velocity_epsilon=self.safety.stop_velocity,
            compensate_coriolis=False,
            max_delta_tau=self.safety.torque_rate,
        )
        try:
            self._tracker.stop(stop)
        except Exception as exc:
            raise RobotError(f"franky: stop failed: {exc}") from exc

    def _end_control(self) -> None:
        self._tracker = None
