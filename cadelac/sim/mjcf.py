"""MJCF of an arm generated from its Pinocchio model.

Generating MuJoCo's model from the very same kinematic tree and inertias that the nominal
model uses is what makes "nominal == simulator without payload" hold to round-off; the
payload is a separate welded body whose mass and centre of mass are set at run time (and,
optionally, carries a passive pendulum: :mod:`cadelac.sim.pendulum`).
Geometry is visual only (capsules, no contacts), so contacts never enter the dynamics.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cadelac.sim.pendulum import pendulum_mjcf

PAYLOAD_BODY = "payload"
EE_SITE = "ee"


def _fmt(v: np.ndarray | list[float]) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(v))


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


def _joint_axis(joint: pin.JointModel) -> np.ndarray:
    short = joint.shortname()
    axes = {"JointModelRX": (1, 0, 0), "JointModelRY": (0, 1, 0), "JointModelRZ": (0, 0, 1)}
    if short in axes:
        return np.array(axes[short], dtype=float)
    if short == "JointModelRevoluteUnaligned":
        return np.asarray(joint.axis, dtype=float)
    raise ValueError(f"only revolute joints are supported, got {short}")


def build_mjcf(
    model: pin.Model,
    ee_frame_id: int,
    *,
    timestep: float = 1e-3,
    integrator: str = "Euler",
    joint_damping: float | np.ndarray = 0.0,
    joint_frictionloss: float | np.ndarray = 0.0,
    joint_range: tuple[np.ndarray, np.ndarray] | None = None,
    torque_limit: np.ndarray | None = None,
    pendulum: bool = False,
) -> str:
    """MJCF text of ``model`` with a payload body at frame ``ee_frame_id``.

    Args:
        model: Pinocchio model, revolute joints in a single chain or tree.
        ee_frame_id: the frame where the payload is welded.
        timestep: physics step [s].
        integrator: MuJoCo integrator name (``Euler``, ``RK4``, ``implicitfast``).
        joint_damping: viscous damping [N·m·s/rad], one value or one per joint (0 = none).
        joint_frictionloss: dry friction [N·m], one value or one per joint (0 = none).
        joint_range: ``(q_min, q_max)`` [rad] as MuJoCo limit constraints (None: unlimited).
        torque_limit: symmetric actuator force range per joint [N·m] (None: unlimited).

    The joints' armature is the Pinocchio model's ``model.armature`` [kg·m²], so a nominal
    model with rotor inertia and its simulated world agree by construction.
        pendulum: also hang a passive 2-DOF pendulum from the payload body (see
            :mod:`cadelac.sim.pendulum`); without it the text is exactly as before.
    """
    nq = model.njoints - 1
    damping = np.broadcast_to(np.asarray(joint_damping, dtype=float), (nq,))
    friction = np.broadcast_to(np.asarray(joint_frictionloss, dtype=float), (nq,))
    armature = np.asarray(model.armature, dtype=float)
    children: dict[int, list[int]] = {i: [] for i in range(model.njoints)}
    for j in range(1, model.njoints):
        children[int(model.parents[j])].append(j)
    ee = model.frames[ee_frame_id]

    def body_xml(j: int, indent: str) -> str:
        placement = model.jointPlacements[j]
        inertia = model.inertias[j]
        I = inertia.inertia
        k = j - 1
        if joint_range is None:
            limit = 'limited="false"'
        else:
            limit = f'limited="true" range="{joint_range[0][k]:.17g} {joint_range[1][k]:.17g}"'
        extra = f' armature="{armature[k]:.17g}"' if armature[k] != 0.0 else ""
        lines = [
            f'{indent}<body name="{model.names[j]}_body" pos="{_fmt(placement.translation)}" '
            f'quat="{_fmt(_quat_wxyz(placement.rotation))}">',
            f'{indent}  <joint name="{model.names[j]}" type="hinge" '
            f'axis="{_fmt(_joint_axis(model.joints[j]))}" '
            f'damping="{damping[k]:.17g}" frictionloss="{friction[k]:.17g}" {limit}{extra}/>',
            f'{indent}  <inertial pos="{_fmt(inertia.lever)}" mass="{inertia.mass:.17g}" '
            f'fullinertia="{_fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])}"/>',
        ]
        for c in children[j]:
            tip = model.jointPlacements[c].translation
            if np.linalg.norm(tip) > 1e-6:
                lines.append(
                    f'{indent}  <geom type="capsule" fromto="0 0 0 {_fmt(tip)}" size="0.04" '
                    'contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>'
                )
        if int(ee.parentJoint) == j:
            lines.append(
                f'{indent}  <body name="{PAYLOAD_BODY}" pos="{_fmt(ee.placement.translation)}" '
                f'quat="{_fmt(_quat_wxyz(ee.placement.rotation))}">'
            )
            # Zero mass until a payload is set; welded bodies may be massless in MuJoCo.
            lines.append(f'{indent}    <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>')
            lines.append(f'{indent}    <site name="{EE_SITE}" size="0.01"/>')
            lines.append(
                f'{indent}    <geom type="sphere" size="0.03" contype="0" conaffinity="0" '
                'rgba="0.8 0.3 0.2 1"/>'
            )
            if pendulum:
                lines.append(pendulum_mjcf(indent + "    "))
            lines.append(f"{indent}  </body>")
        for c in children[j]:
            lines.append(body_xml(c, indent + "  "))
        lines.append(f"{indent}</body>")
        return "\n".join(lines)

    roots = "\n".join(body_xml(c, "    ") for c in children[0])

    def force_range(j: int) -> str:
        if torque_limit is None:
            return 'ctrllimited="false"'
        t = float(torque_limit[j - 1])
        return f'ctrllimited="false" forcelimited="true" forcerange="{-t:.17g} {t:.17g}"'

    actuators = "\n".join(
        f'    <motor name="{model.names[j]}_motor" joint="{model.names[j]}" gear="1" '
        f"{force_range(j)}/>"
        for j in range(1, model.njoints)
    )
    g = model.gravity.linear
    return f"""<mujoco model="{model.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="{integrator}" gravity="{_fmt(g)}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom type="plane" size="2 2 0.1" contype="0" conaffinity="0" rgba="0.3 0.3 0.35 1"/>
{roots}
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""
