"""Joint and actuator model of an arm: what a URDF's rigid bodies leave out.

On a geared torque-controlled arm each joint adds, to the rigid-body torque,

    tau_joint = a_i qdd_i + d_i qd_i + f_i sign(qd_i)        (a reflected rotor inertia
                                                             [kg·m²], d viscous damping
                                                             [N·m·s/rad], f Coulomb friction
                                                             [N·m])

The rotor inertia ``a`` is known to a user (datasheets, the manufacturer's model) and belongs
in the nominal model (Pinocchio's ``model.armature``); damping and friction are what a learned
residual has to pick up, so they live in the simulated world only (MuJoCo's ``armature``,
``damping`` and ``frictionloss`` joint attributes).
"""

from __future__ import annotations

from dataclasses import dataclass

from cadelac.config import bounded, check_fields
from cadelac.errors import ConfigError


@dataclass(frozen=True)
class JointDynamics:
    """Per-joint armature, viscous damping and Coulomb friction, with where they come from.

    Attributes:
        armature: reflected rotor inertia per joint [kg·m²].
        damping: viscous friction coefficient per joint [N·m·s/rad].
        frictionloss: Coulomb (dry) friction per joint [N·m].
        source: the identification the numbers come from (shown in run metadata).
    """

    armature: tuple[float, ...] = bounded(ge=0.0, le=10.0)
    damping: tuple[float, ...] = bounded(ge=0.0, le=100.0)
    frictionloss: tuple[float, ...] = bounded(ge=0.0, le=100.0)
    source: str = ""

    def __post_init__(self) -> None:
        check_fields(self)
        n = len(self.armature)
        if len(self.damping) != n or len(self.frictionloss) != n:
            raise ConfigError(
                f"joint dynamics need one value per joint: armature {n}, damping "
                f"{len(self.damping)}, frictionloss {len(self.frictionloss)}"
            )

    @property
    def nq(self) -> int:
        return len(self.armature)

    @classmethod
    def ideal(cls, nq: int) -> JointDynamics:
        """Joints without rotor inertia or friction (the idealised arm)."""
        zero = (0.0,) * nq
        return cls(zero, zero, zero, "ideal joints (none)")

    def check_joints(self, nq: int, robot: str) -> None:
        if self.nq != nq:
            raise ConfigError(f"{robot}: joint dynamics for {self.nq} joints, the arm has {nq}")


#: franky-sim's identified FR3 model (franky-sim 1.0.4, ``franky_sim/assets/fr3.xml``):
#: armature 0.195 kg·m² on joints 1-4 and 0.074 on 5-7, damping 0.21 N·m·s/rad on every
#: joint, frictionloss 1.137 N·m on joints 1-4 and 0.763, 0.44, 0.248 on joints 5, 6, 7.
FR3_JOINT_DYNAMICS = JointDynamics(
    armature=(0.195,) * 4 + (0.074,) * 3,
    damping=(0.21,) * 7,
    frictionloss=(1.137,) * 4 + (0.763, 0.44, 0.248),
    source="franky-sim 1.0.4 franky_sim/assets/fr3.xml (identified FR3)",
)

#: The Panda shares the FR3's drive train design; no published identification of its rotor
#: inertia and friction ships with the installed packages, so the FR3 figures stand in,
#: stated as such.
PANDA_JOINT_DYNAMICS = JointDynamics(
    armature=FR3_JOINT_DYNAMICS.armature,
    damping=FR3_JOINT_DYNAMICS.damping,
    frictionloss=FR3_JOINT_DYNAMICS.frictionloss,
    source="the FR3's identified figures (franky-sim 1.0.4 fr3.xml), standing in for the Panda",
)
