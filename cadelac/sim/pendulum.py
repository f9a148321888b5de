"""A payload that swings: a point mass hanging from the end-effector on a passive pendulum.

In the paper's pick-and-place experiment the gym weight hung in a strap whose slack "allows
the gym weight to swing, changing the relative position of the load's centre of mass". The
simulator models that as a bob of mass ``m`` [kg] at distance ``L`` [m] below a pivot in the
end-effector frame, on two passive hinges about the EE's x and y axes (a universal joint),
each with viscous damping ``c`` [N·m·s/rad]. Nothing drives it and the nominal model knows
nothing of it; the arm feels it only through the reaction at the pivot.

Small-angle physics of each hinge: ``m L² θ̈ + c θ̇ + m g L θ = -m L a_⊥`` (``a_⊥`` the pivot's
acceleration across the strap), so ``ω_n = sqrt(g / L)`` and the damping is given as the
ratio ``ζ = c / (2 m L² ω_n)``; ``c`` scales with the mass set at run time.

The strap (an ideal hinge) passes only a force through the pivot, plus the small damping
torque, so the best *rigid* payload (:meth:`PendulumPayload.as_rigid`, the one an oracle can
know) is the mass **at the pivot**: it gives the right static load for every EE orientation.
A rigid mass at ``pivot + (0, 0, L)`` would not: once the EE tilts, it predicts a moment
``m g L sin(tilt)`` on the wrist that the hanging weight never exerts (an MPC told that
payload saturates the wrist and tilts away). What no rigid model captures is that
the bob's acceleration differs from the pivot's while it swings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadelac.errors import ConfigError
from cadelac.robot.payload import Payload

PENDULUM_BODY = "pendulum"
PENDULUM_JOINTS = ("pendulum_x", "pendulum_y")  # hinge axes: EE x, then (rotated) y
# Armature [kg·m²] on the pendulum's hinges while it carries no mass: keeps MuJoCo's mass
# matrix positive definite without any coupling to the arm (a massless bob exerts nothing).
EMPTY_ARMATURE = 1e-6
GRAVITY = 9.81  # [m/s²], only for the damping-ratio conversion


@dataclass(frozen=True)
class PendulumPayload:
    """A swinging point mass below the end-effector.

    Attributes:
        mass: bob mass [kg]; 0 = no pendulum (the hinges stay, inert).
        length: pivot-to-bob distance [m].
        damping_ratio: ``ζ`` of each hinge's small oscillations [-].
        pivot: pivot position [m] in the EE frame.
    """

    mass: float
    length: float = 0.15
    damping_ratio: float = 0.3
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not np.isfinite(self.mass) or self.mass < 0:
            raise ConfigError(f"pendulum mass must be finite and >= 0 kg, got {self.mass}")
        if not np.isfinite(self.length) or not self.length > 0:
            raise ConfigError(f"pendulum length must be > 0 m, got {self.length}")
        if not np.isfinite(self.damping_ratio) or self.damping_ratio < 0:
            raise ConfigError(f"pendulum damping ratio must be >= 0, got {self.damping_ratio}")
        if len(self.pivot) != 3 or not np.all(np.isfinite(self.pivot)):
            raise ConfigError(f"pendulum pivot must be 3 finite numbers [m], got {self.pivot}")
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "length", float(self.length))
        object.__setattr__(self, "pivot", tuple(float(p) for p in self.pivot))

    @property
    def natural_frequency(self) -> float:
        """Small-oscillation ``ω_n = sqrt(g / L)`` [rad/s]."""
        return float(np.sqrt(GRAVITY / self.length))

    @property
    def damping(self) -> float:
        """Hinge damping ``c = 2 ζ m L² ω_n`` [N·m·s/rad]."""
        return 2.0 * self.damping_ratio * self.mass * self.length**2 * self.natural_frequency

    def as_rigid(self) -> Payload:
        """The rigid point mass with the same static load: the bob's mass at the pivot."""
        return Payload(self.mass, self.pivot)


def rigid_equivalent(payload: Payload, pendulum: PendulumPayload | None) -> Payload:
    """One point mass for ``payload`` plus the pendulum as rigid (mass-weighted CoM) [kg, m]."""
    if pendulum is None or pendulum.mass == 0.0:
        return payload
    rest = pendulum.as_rigid()
    total = payload.mass + rest.mass
    com = (payload.mass * payload.com_array + rest.mass * rest.com_array) / total
    return Payload(total, (float(com[0]), float(com[1]), float(com[2])))


def pendulum_mjcf(indent: str) -> str:
    """MJCF of the pendulum body, to sit inside the payload body (mass set at run time).

    The placeholder mass and geometry only make the model compile; :class:`ArmSim` sets the
    mass, bob position, damping and armature from a :class:`PendulumPayload` (or clears them).
    """
    length = PendulumPayload(0.0).length
    return "\n".join(
        [
            f'{indent}<body name="{PENDULUM_BODY}" pos="0 0 0">',
            f'{indent}  <joint name="{PENDULUM_JOINTS[0]}" type="hinge" axis="1 0 0" '
            f'damping="0" armature="{EMPTY_ARMATURE}" limited="false"/>',
            f'{indent}  <joint name="{PENDULUM_JOINTS[1]}" type="hinge" axis="0 1 0" '
            f'damping="0" armature="{EMPTY_ARMATURE}" limited="false"/>',
            f'{indent}  <inertial pos="0 0 {length}" mass="1" diaginertia="1e-6 1e-6 1e-6"/>',
            f'{indent}  <geom name="{PENDULUM_BODY}_strap" type="capsule" '
            f'fromto="0 0 0 0 0 {length}" size="0.005" contype="0" conaffinity="0" '
            'rgba="0.2 0.2 0.2 1"/>',
            f'{indent}  <geom name="{PENDULUM_BODY}_bob" type="sphere" pos="0 0 {length}" '
            'size="0.04" contype="0" conaffinity="0" rgba="0.2 0.4 0.8 1"/>',
            f"{indent}</body>",
        ]
    )
