"""A mock robot for tests: simple dynamics, scripted faults, full command log.

With a ``nominal`` model the arm follows its rigid-body dynamics with gravity compensated
perfectly, ``qdd = ABA(q, qd, tau + g(q))``; without one each joint follows
``I qdd = tau - b qd``. Semi-implicit Euler at 1 ms, no MuJoCo. Tests can put the arm anywhere
(:meth:`MockRobot.teleport`), make a cycle raise (``fail_at``) and read every command sent.
"""

from __future__ import annotations

import numpy as np

from cadelac.deploy.robots.base import JointCommand, Robot, RobotError, RobotState
from cadelac.deploy.robots.pacing import Pacer
from cadelac.deploy.safety import SafetyConfig
from cadelac.robot.nominal import NominalModel
from cadelac.robot.spec import RobotSpec


class MockRobot(Robot):
    """In-memory robot.

    Args:
        inertia: joint inertia [kg·m²] (scalar or (nq,)), without ``nominal``.
        damping: viscous friction b [N·m·s/rad].
        realtime: pace to wall time (for threading tests).
        fail_at: raise :class:`RobotError` in this ``wait_cycle`` call (0-based), if set.
        nominal: rigid-body model to simulate (gravity compensated perfectly).
    """

    backend = "mock"

    def __init__(
        self,
        spec: RobotSpec,
        safety: SafetyConfig | None = None,
        *,
        q0: np.ndarray | None = None,
        inertia: float | np.ndarray = 0.5,
        damping: float = 0.5,
        realtime: bool = False,
        fail_at: int | None = None,
        nominal: NominalModel | None = None,
    ) -> None:
        super().__init__(spec, safety)
        self.realtime = realtime
        self.q = spec.q_home.copy() if q0 is None else np.asarray(q0, dtype=float).copy()
        self.qd = np.zeros(spec.nq)
        self.t = 0.0
        self.inertia = np.broadcast_to(np.asarray(inertia, dtype=float), (spec.nq,)).copy()
        self.damping = float(damping)
        self.fail_at = fail_at
        self.nominal = nominal
        self.cycles = 0
        self.sent: list[np.ndarray] = []
        self.calls: list[str] = []
        self._tau = np.zeros(spec.nq)
        self._pacer = Pacer(self.period)

    def teleport(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        self.q = np.asarray(q, dtype=float).copy()
        self.qd = np.zeros(self.spec.nq) if qd is None else np.asarray(qd, dtype=float).copy()

    def _connect(self) -> None:
        self.calls.append("connect")

    def _disconnect(self) -> None:
        self.calls.append("disconnect")

    def _read_state(self) -> RobotState:
        return RobotState(self.q.copy(), self.qd.copy(), self.t, self._tau.copy())

    def _start_control(self) -> RobotState:
        self.calls.append("start_control")
        self._pacer.reset()
        return self._read_state()

    def _send(self, tau: np.ndarray, cmd: JointCommand) -> None:
        self._tau = tau.copy()
        self.sent.append(tau.copy())

    def _wait_cycle(self) -> RobotState:
        if self.fail_at is not None and self.cycles == self.fail_at:
            self.cycles += 1
            raise RobotError("mock: scripted communication fault")
        self.cycles += 1
        if self.nominal is not None:
            tau = self._tau + self.nominal.gravity(self.q) - self.damping * self.qd
            qdd = self.nominal.aba(self.q, self.qd, tau)
        else:
            qdd = (self._tau - self.damping * self.qd) / self.inertia
        self.qd = self.qd + self.period * qdd
        self.q = self.q + self.period * self.qd
        self.t += self.period
        if self.realtime:
            self._pacer.wait()
        return self._read_state()

    def _end_control(self) -> None:
        self.calls.append("end_control")
        self._tau = np.zeros(self.spec.nq)
