"""``--robot panda-py://HOST``: an original Panda through panda-py (libfranka 0.9.2).

panda-py runs its ``AppliedTorque`` controller in C++ at 1 kHz (damping and filtering set
to none, so it applies our torque as is; the robot adds gravity) and paces Python through a
1 kHz context. Written against panda-py 1.1's API; not testable here, as franky-sim speaks
the FR3 protocol that libfranka 0.9 does not.
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np

from cadelac.deploy.robots.base import JointCommand, Robot, RobotError, RobotState
from cadelac.deploy.safety import SafetyConfig
from cadelac.robot.spec import RobotSpec


class PandaPyRobot(Robot):
    """panda-py torque control of a Panda (FCI with libfranka 0.9)."""

    backend = "panda-py"

    def __init__(self, spec: RobotSpec, safety: SafetyConfig | None = None, *, host: str) -> None:
        super().__init__(spec, safety)
        self.address = host
        self._panda: Any = None
        self._ctrl: Any = None
        self._ctx: Any = None

    def _connect(self) -> None:
        try:
            import panda_py
            import panda_py.controllers
        except ImportError as exc:
            raise RobotError("the panda-py backend needs `pip install 'cadelac[robot]'`") from exc
        self._pp = panda_py
        try:
            self._panda = panda_py.Panda(self.address)
        except Exception as exc:
            raise RobotError(f"panda-py: cannot connect to {self.address}: {exc}") from exc

    def _disconnect(self) -> None:
        self._panda = None

    def _read_state(self) -> RobotState:
        s = self._panda.get_state()
        return RobotState(
            np.asarray(s.q, dtype=float),
            np.asarray(s.dq, dtype=float),
            float(s.time.to_sec()),
            np.asarray(s.tau_J, dtype=float),
        )

    def _start_control(self) -> RobotState:
        try:
            self._ctrl = self._pp.controllers.AppliedTorque(
                damping=np.zeros(self.spec.nq), filter_coeff=1.0
            )
            self._panda.start_controller(self._ctrl)
            self._ctx = self._panda.create_context(frequency=1.0 / self.period)
        except Exception as exc:
            raise RobotError(f"panda-py: cannot start torque control: {exc}") from exc
        return self._read_state()

    def _send(self, tau: np.ndarray, cmd: JointCommand) -> None:
        self._ctrl.set_control(tau)

    def _wait_cycle(self) -> RobotState:
        if not self._ctx.ok():
            raise RobotError("panda-py: the controller stopped (reflex or error)")
        return self._read_state()

    def _end_control(self) -> None:
        with contextlib.suppress(Exception):
            self._panda.stop_controller()
        self._ctrl = self._ctx = None
