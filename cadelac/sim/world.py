"""The simulated world: a torque-controlled arm in MuJoCo with a payload at the end-effector.

Physics runs at ``physics_dt`` (1 kHz by default); :meth:`ArmSim.step` holds a torque for one
control period (zero-order hold, 50 Hz by default). The payload (mass [kg], centre of mass
[m] in the EE frame) can be changed at any time, e.g. for pick and drop events. With
``SimConfig(pendulum=True)`` the world also holds a passive swinging payload
(:mod:`cadelac.sim.pendulum`); the arm's state ``q``, ``qd`` stays the ``nq`` arm joints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import mujoco
import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.errors import ConfigError
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec
from cadelac.sim.mjcf import EE_SITE, PAYLOAD_BODY, build_mjcf
from cadelac.sim.pendulum import (
    EMPTY_ARMATURE,
    PENDULUM_BODY,
    PENDULUM_JOINTS,
    PendulumPayload,
)

INTEGRATORS = ("Euler", "RK4", "implicitfast", "implicit")
World = Literal["ideal", "realistic"]

SENSOR_NOISE: dict[str, dict[str, float]] = {
    "ideal": {"q_noise_std": 0.0, "qd_noise_std": 0.0},
    # A Franka's joint positions come from high-resolution encoders (q: 1e-4 rad is generous);
    # its velocities are differentiated from them. qd: 5e-3 rad/s makes the 50 Hz forward
    # difference qdd = (qd_k+1 - qd_k) / dt carry sqrt(2) 5e-3 / 0.02 = 0.35 rad/s² of noise
    # (variance 0.125 rad²/s⁴), inside the range of the paper's Table III var(qdd),
    # 0.03-0.65 rad²/s⁴, which that table gives for exactly this estimate.
    "realistic": {"q_noise_std": 1e-4, "qd_noise_std": 5e-3},
}
"""Default white sensor noise per world [rad], [rad/s]; the commanded torque is known
exactly (no measured torque enters the pipeline, so none is simulated)."""


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings.

    Attributes:
        physics_dt: MuJoCo step [s].
        control_dt: zero-order-hold period of :meth:`ArmSim.step` [s]; a multiple of physics_dt.
        integrator: MuJoCo integrator.
        q_noise_std: white measurement noise on q [rad] (0 = exact; default: the world's,
            :data:`SENSOR_NOISE`).
        qd_noise_std: white measurement noise on qd [rad/s] (0 = exact; default: the
            world's).
        joint_damping: unmodelled viscous joint damping [N·m·s/rad].
        joint_frictionloss: unmodelled dry joint friction [N·m].
        friction_scale: factor on the identified viscous damping and Coulomb friction of the
            realistic world (1 = the identified joint model; 0 = a frictionless arm that keeps
            the rotor inertia and the limits, for friction-sensitivity studies and for
            diagnoses that must separate the payload's residual from the friction's).
        pendulum: add the passive pendulum's two hinges below the EE (massless until
            :meth:`ArmSim.set_pendulum`); False keeps the model exactly the plain arm.
        world: ``"ideal"``: the URDF's rigid bodies only (no rotor inertia, friction, joint
            or torque limits), the simulator of the project so far. ``"realistic"``: the
            robot spec's identified joint model (:mod:`cadelac.robot.joints`: armature,
            viscous damping and Coulomb friction per joint), its position limits as MuJoCo
            limit constraints and its torque limits at the actuators, and noisy joint
            sensors; ``joint_damping`` and ``joint_frictionloss`` then add to the identified
            values. The default.
    """

    physics_dt: float = bounded(1e-3, gt=0.0, le=0.1)
    control_dt: float = bounded(0.02, gt=0.0, le=1.0)
    integrator: str = "Euler"
    q_noise_std: float | None = bounded(None, ge=0.0, le=1.0)
    qd_noise_std: float | None = bounded(None, ge=0.0, le=10.0)
    joint_damping: float = bounded(0.0, ge=0.0, le=1000.0)
    joint_frictionloss: float = bounded(0.0, ge=0.0, le=1000.0)
    friction_scale: float = bounded(1.0, ge=0.0, le=10.0)
    pendulum: bool = False
    world: World = "realistic"

    def __post_init__(self) -> None:
        check_fields(self)
        if self.world == "ideal" and self.friction_scale != 1.0:
            raise ConfigError(
                "friction_scale scales the identified joint friction, which the ideal world "
                "does not have (use joint_damping / joint_frictionloss there)"
            )
        for name, value in SENSOR_NOISE[self.world].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"control_dt ({self.control_dt} s) must be a whole multiple of physics_dt "
                f"({self.physics_dt} s)"
            )
        if self.integrator not in INTEGRATORS:
            raise ConfigError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")

    @property
    def substeps(self) -> int:
        return round(self.control_dt / self.physics_dt)


class Measurement(NamedTuple):
    """What the controller sees: possibly noisy joint positions [rad] and velocities [rad/s]."""

    q: np.ndarray
    qd: np.ndarray


class ArmSim:
    """MuJoCo simulation of ``spec`` driven by joint torques.

    The MJCF is generated from the same Pinocchio model as :class:`NominalModel`, so that with
    no payload the two agree to round-off.
    """

    def __init__(
        self,
        spec: RobotSpec,
        config: SimConfig | None = None,
        *,
        seed: int | None = None,
        nominal: NominalModel | None = None,
    ) -> None:
        self.spec = spec
        self.config = config or SimConfig()
        cfg = self.config
        if cfg.world == "realistic":
            # The world is the real arm whatever model the controller uses: rotor inertia,
            # friction and limits come from the robot spec.
            joints = spec.joint_dynamics
            world = NominalModel(spec, armature=True)
            xml = build_mjcf(
                world.model,
                world.ee_frame_id,
                timestep=cfg.physics_dt,
                integrator=cfg.integrator,
                joint_damping=cfg.friction_scale * np.asarray(joints.damping) + cfg.joint_damping,
                joint_frictionloss=cfg.friction_scale * np.asarray(joints.frictionloss)
                + cfg.joint_frictionloss,
                joint_range=(spec.q_lower, spec.q_upper),
                torque_limit=spec.tau_limit,
                pendulum=cfg.pendulum,
            )
        else:
            nominal = nominal or NominalModel(spec)
            xml = build_mjcf(
                nominal.model,
                nominal.ee_frame_id,
                timestep=cfg.physics_dt,
                integrator=cfg.integrator,
                joint_damping=cfg.joint_damping,
                joint_frictionloss=cfg.joint_frictionloss,
                pendulum=cfg.pendulum,
            )
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._payload_id = self.model.body(PAYLOAD_BODY).id
        self._ee_site = self.model.site(EE_SITE).id
        # The compiler flags a massless body as "inertial frame == body frame" and would then
        # ignore body_ipos; the payload's CoM moves, so clear that shortcut.
        self.model.body_sameframe[self._payload_id] = 0
        self.rng = np.random.default_rng(seed)
        self.payload = NO_PAYLOAD
        self.nq = spec.nq
        self.pendulum: PendulumPayload | None = None
        if self.config.pendulum:
            self._pendulum_id = self.model.body(PENDULUM_BODY).id
            self._pendulum_dofs = np.array(
                [self.model.jnt_dofadr[self.model.joint(j).id] for j in PENDULUM_JOINTS]
            )
            self._pendulum_qpos = np.array(
                [self.model.jnt_qposadr[self.model.joint(j).id] for j in PENDULUM_JOINTS]
            )
            self.model.body_sameframe[self._pendulum_id] = 0
            self.set_pendulum(None)

    # --- state ------------------------------------------------------------------------------
    def reset(
        self,
        q: np.ndarray,
        qd: np.ndarray | None = None,
        payload: Payload = NO_PAYLOAD,
        pendulum: PendulumPayload | None = None,
    ) -> None:
        """Put the arm at ``(q, qd)`` at time 0 with ``payload`` (and ``pendulum``) attached.

        A pendulum starts hanging along the EE's z axis, at rest relative to the EE.
        """
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[: self.nq] = q
        self.data.qvel[: self.nq] = 0.0 if qd is None else qd
        self.set_payload(payload)
        if self.config.pendulum or pendulum is not None:
            self.set_pendulum(pendulum)
        mujoco.mj_forward(self.model, self.data)

    def set_payload(self, payload: Payload) -> None:
        """Attach ``payload`` (a point mass) now; takes effect from the next physics step."""
        pid = self._payload_id
        self.model.body_mass[pid] = payload.mass
        self.model.body_ipos[pid] = payload.com_array
        self.model.body_inertia[pid] = 0.0
        self.payload = payload

    def set_pendulum(self, pendulum: PendulumPayload | None) -> None:
        """Hang ``pendulum`` from the EE now (None or mass 0: the hinges stay, inert).

        Raises:
            ConfigError: a massive pendulum on a world built without ``SimConfig.pendulum``.
        """
        if not self.config.pendulum:
            if pendulum is not None and pendulum.mass > 0:
                raise ConfigError(
                    "this world has no pendulum: build it with SimConfig(pendulum=True)"
                )
            return
        m = self.model
        pid, dofs = self._pendulum_id, self._pendulum_dofs
        if pendulum is None or pendulum.mass == 0.0:
            m.body_mass[pid] = 0.0
            m.dof_damping[dofs] = 0.0
            m.dof_armature[dofs] = EMPTY_ARMATURE
            self.pendulum = None
        else:
            m.body_pos[pid] = pendulum.pivot
            m.body_mass[pid] = pendulum.mass
            m.body_ipos[pid] = (0.0, 0.0, pendulum.length)
            m.dof_damping[dofs] = pendulum.damping
            m.dof_armature[dofs] = 0.0
            # Visual only: strap and bob follow the length.
            strap, bob = m.geom(f"{PENDULUM_BODY}_strap").id, m.geom(f"{PENDULUM_BODY}_bob").id
            m.geom_pos[strap] = (0.0, 0.0, pendulum.length / 2)
            m.geom_size[strap, 1] = pendulum.length / 2
            m.geom_pos[bob] = (0.0, 0.0, pendulum.length)
            self.pendulum = pendulum
        m.body_inertia[pid] = 0.0  # a point mass

    def pendulum_angles(self) -> np.ndarray:
        """The pendulum's hinge angles about the EE's x and y axes [rad] (zeros without one)."""
        if not self.config.pendulum:
            return np.zeros(2)
        return self.data.qpos[self._pendulum_qpos].copy()

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        """True joint positions [rad] of the arm."""
        return self.data.qpos[: self.nq].copy()

    @property
    def qd(self) -> np.ndarray:
        """True joint velocities [rad/s] of the arm."""
        return self.data.qvel[: self.nq].copy()

    def measure(self) -> Measurement:
        """Joint state as a sensor reports it (with the configured white noise)."""
        q, qd = self.q, self.qd
        sq, sqd = self.config.q_noise_std or 0.0, self.config.qd_noise_std or 0.0
        if sq > 0:
            q = q + self.rng.normal(0.0, sq, self.nq)
        if sqd > 0:
            qd = qd + self.rng.normal(0.0, sqd, self.nq)
        return Measurement(q, qd)

    def ee_position(self) -> np.ndarray:
        """True end-effector position [m] in the world frame."""
        return self.data.site_xpos[self._ee_site].copy()

    # --- stepping ---------------------------------------------------------------------------
    def step(self, tau: np.ndarray, substeps: int | None = None) -> np.ndarray:
        """Apply ``tau`` [N·m] with zero-order hold for one control period (or ``substeps``).

        Returns the true joint acceleration [rad/s²] at the start of the period, i.e. the
        forward dynamics at the current state under ``tau``.
        """
        n = self.config.substeps if substeps is None else substeps
        self.data.ctrl[:] = tau
        if self.config.integrator == "RK4":
            # mj_RungeKutta leaves the last stage's acceleration in qacc, not the start's.
            mujoco.mj_forward(self.model, self.data)
            qacc = self.data.qacc[: self.nq].copy()
            mujoco.mj_step(self.model, self.data, nstep=n)
            return qacc
        # With Euler/implicit integrators mj_step computes the acceleration of the state it
        # starts from, so the first sub-step's qacc is the acceleration at the sample time.
        mujoco.mj_step(self.model, self.data)
        qacc = self.data.qacc[: self.nq].copy()
        if n > 1:
            mujoco.mj_step(self.model, self.data, nstep=n - 1)
        return qacc

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel)))
