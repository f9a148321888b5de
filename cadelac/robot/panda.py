"""The 7-DOF Franka Emika Panda, from the ``example-robot-data`` URDF.

Limits are those of the paper's data-collection and controller tables (Appendix A/B);
the fingers are locked (their mass is merged into the hand).
"""

from __future__ import annotations

import importlib.metadata
from functools import cache
from pathlib import Path

from cadelac.robot.joints import PANDA_JOINT_DYNAMICS
from cadelac.robot.spec import RobotSpec, register_robot

PANDA_Q_MIN = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
PANDA_Q_MAX = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
# The paper bounds reference velocities by 2 rad/s on every joint (data-collection table).
PANDA_QD_MAX = (2.0,) * 7
PANDA_TAU_MAX = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
PANDA_Q0 = (0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398)


@cache
def example_robot_data_dir() -> Path:
    """``share/example-robot-data/robots`` inside the installed wheel (it has no Python module)."""
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError as exc:  # pragma: no cover - install problem
        raise RuntimeError("the 'example-robot-data' package is not installed") from exc
    for f in files:
        parts = Path(str(f)).parts
        if "robots" in parts and parts[-1].endswith(".urdf"):
            p = Path(str(f.locate()))
            return p.parents[len(parts) - parts.index("robots") - 2]
    raise RuntimeError("example-robot-data ships no URDF robots directory")


@register_robot("panda")
def panda() -> RobotSpec:
    return RobotSpec(
        name="panda",
        urdf_path=example_robot_data_dir() / "panda_description" / "urdf" / "panda.urdf",
        joint_names=tuple(f"panda_joint{i}" for i in range(1, 8)),
        locked_joints=("panda_finger_joint1", "panda_finger_joint2"),
        ee_frame="panda_hand",
        q_min=PANDA_Q_MIN,
        q_max=PANDA_Q_MAX,
        qd_max=PANDA_QD_MAX,
        tau_max=PANDA_TAU_MAX,
        q0=PANDA_Q0,
        joints=PANDA_JOINT_DYNAMICS,
    )
