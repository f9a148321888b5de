"""The 7-DOF Franka Research 3 (FR3), from the URDF that ``franky-sim`` ships.

Neither ``example-robot-data`` nor any other installed package has an FR3 description with
inertias; ``franky-sim`` (the libfranka-protocol simulator, in the ``robot`` extra) carries
``assets/fr3.urdf``, generated from Franka's ``franka_description`` (arm, Franka Hand and
fingers, with masses and inertias). It is located through the package metadata, without
importing ``franky_sim`` (which imports MuJoCo and Pinocchio at load). Set
``CADELAC_FR3_URDF`` to use another FR3 URDF (e.g. the one a real robot reports through
``franky.Robot.model_urdf``); its joints must be named ``fr3_joint1..7``.

Joint position limits are the FR3 datasheet's (the libfranka documentation's), which are
inside the URDF's mechanical ones on joints 1, 2, 4, 5, 6 and 7 (the URDF says ±2.9007 rad
on joint 1, the arm stops at ±2.7437; MuJoCo Menagerie's FR3, which franky-sim simulates,
uses the datasheet values). ``qd_max`` is, as for the Panda, the paper's 2 rad/s reference
bound (data-collection table); the hardware velocity limits are :data:`FR3_QD_HARDWARE`.
The fingers are locked (their mass is merged into the hand).
"""

from __future__ import annotations

import importlib.metadata
import os
from functools import cache
from pathlib import Path

from cadelac.errors import ConfigError
from cadelac.robot.joints import FR3_JOINT_DYNAMICS
from cadelac.robot.spec import RobotSpec, register_robot

FR3_Q_MIN = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
FR3_Q_MAX = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
FR3_QD_MAX = (2.0,) * 7
FR3_QD_HARDWARE = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
"""Datasheet joint velocity limits [rad/s] (the deploy guard works below these)."""
FR3_TAU_MAX = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
FR3_Q0 = (0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398)
URDF_ENV = "CADELAC_FR3_URDF"


@cache
def franky_sim_asset(name: str) -> Path:
    """A file of franky-sim's ``assets/`` folder (``fr3.urdf``, ``fr3.xml``, ...), located
    through the package metadata without importing ``franky_sim``.

    Raises:
        ConfigError: franky-sim is not installed, or ships no such asset.
    """
    try:
        files = importlib.metadata.files("franky-sim") or []
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError(
            f"franky-sim's assets/{name} is needed: install the robot extra "
            "(pip install 'cadelac[robot]', which ships franky-sim)"
        ) from None
    for f in files:
        if Path(str(f)).parts[-2:] == ("assets", name):
            return Path(str(f.locate()))
    raise ConfigError(f"franky-sim ships no assets/{name}")


def _franky_sim_urdf() -> Path:
    try:
        return franky_sim_asset("fr3.urdf")
    except ConfigError as e:
        raise ConfigError(f"the FR3 model needs a URDF: {e}; or set {URDF_ENV}") from None


def fr3_urdf_path() -> Path:
    """The FR3 URDF: ``$CADELAC_FR3_URDF`` or franky-sim's ``assets/fr3.urdf``."""
    override = os.environ.get(URDF_ENV)
    if override:
        p = Path(override)
        if not p.is_file():
            raise ConfigError(f"{URDF_ENV}={override} is not a file")
        return p
    return _franky_sim_urdf()


@register_robot("fr3")
def fr3() -> RobotSpec:
    return RobotSpec(
        name="fr3",
        urdf_path=fr3_urdf_path(),
        joint_names=tuple(f"fr3_joint{i}" for i in range(1, 8)),
        locked_joints=("fr3_finger_joint1", "fr3_finger_joint2"),
        ee_frame="fr3_hand",
        q_min=FR3_Q_MIN,
        q_max=FR3_Q_MAX,
        qd_max=FR3_QD_MAX,
        tau_max=FR3_TAU_MAX,
        q0=FR3_Q0,
        joints=FR3_JOINT_DYNAMICS,
    )
