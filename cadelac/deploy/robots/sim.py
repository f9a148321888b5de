"""``--robot sim``: the arm in an in-process MuJoCo world (:class:`~cadelac.sim.world.ArmSim`).

The backend emulates a Franka's internal gravity compensation: the torque applied in the
simulation is ``tau_cmd + g_nom(q)`` with the nominal model *without* payload (as the real
robot compensates its own model), so the deploy law with ``- g_nom(q)`` applies unchanged and
a payload shows up as a residual. With ``realtime`` the physics advances one 1 ms step per
1 ms of wall time, so the MPC worker sees the same timing as on a robot; without it the loop
runs as fast as it can (use an inline feed-forward then).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cadelac.deploy.robots.base import JointCommand, Robot, RobotState
from cadelac.deploy.robots.pacing import Pacer
from cadelac.deploy.safety import SafetyConfig
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec
from cadelac.sim.world import ArmSim, SimConfig


class SimRobot(Robot):
    """A simulated torque-controlled arm at 1 kHz.

    Args:
        spec: the arm.
        safety: clamp/rate limit and stop settings.
        q0: initial configuration (default: the spec's home) [rad].
        payload: attached at connect.
        realtime: pace to wall time.
        sim_config: physics settings (``physics_dt`` = ``control_dt`` = 1 ms is enforced).
        emulate_gravity_compensation: add ``g_nom(q)`` to every command as a Franka does.
    """

    backend = "sim"

    def __init__(
        self,
        spec: RobotSpec,
        safety: SafetyConfig | None = None,
        *,
        q0: np.ndarray | None = None,
        payload: Payload = NO_PAYLOAD,
        realtime: bool = True,
        sim_config: SimConfig | None = None,
        emulate_gravity_compensation: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__(spec, safety)
        base = sim_config or SimConfig()
        # The robot's own 1 kHz loop, whatever period the caller's config had; every joint and
        # sensor setting carries over. The deploy world has no pendulum.
        self._sim_config = replace(base, physics_dt=1e-3, control_dt=1e-3, pendulum=False)
        self.realtime = realtime
        self.gravity_compensated = emulate_gravity_compensation
        self._q0 = spec.q_home.copy() if q0 is None else np.asarray(q0, dtype=float).copy()
        self._payload = payload
        self._seed = seed
        self._pacer = Pacer(self.period)
        self.missed_ticks = 0
        self.sim: ArmSim | None = None
        self.applied: np.ndarray | None = None  # torque applied in the physics last cycle

    def set_payload(self, payload: Payload) -> None:
        """Attach ``payload`` now (pick/drop events of a scenario)."""
        self._payload = payload
        if self.sim is not None:
            self.sim.set_payload(payload)

    def _connect(self) -> None:
        self._nominal = NominalModel(self.spec)
        self.sim = ArmSim(self.spec, self._sim_config, seed=self._seed, nominal=self._nominal)
        self.sim.reset(self._q0, None, self._payload)
        self._tau = np.zeros(self.spec.nq)

    def _disconnect(self) -> None:
        self.sim = None

    def _read_state(self) -> RobotState:
        assert self.sim is not None
        m = self.sim.measure()
        return RobotState(m.q, m.qd, self.sim.time, self.applied)

    def _start_control(self) -> RobotState:
        self._tau = np.zeros(self.spec.nq)
        self._pacer.reset()
        return self._read_state()

    def _send(self, tau: np.ndarray, cmd: JointCommand) -> None:
        self._tau = tau.copy()

    def _wait_cycle(self) -> RobotState:
        assert self.sim is not None
        applied = self._tau
        if self.gravity_compensated:
            applied = applied + self._nominal.gravity(self.sim.q)
        self.sim.step(applied, substeps=1)
        self.applied = applied
        if self.realtime:
            self.missed_ticks += self._pacer.wait()
        return self._read_state()

    def _end_control(self) -> None:
        self._tau = np.zeros(self.spec.nq)
