"""Robot descriptions, limits, payloads and the nominal (Pinocchio) model."""

from cadelac.robot import fr3 as _fr3  # noqa: F401  (registers "fr3")
from cadelac.robot import panda as _panda  # noqa: F401  (registers "panda")
from cadelac.robot.nominal import NominalModel, build_pinocchio_model
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec, available_robots, get_robot, register_robot

__all__ = [
    "NO_PAYLOAD",
    "NominalModel",
    "Payload",
    "RobotSpec",
    "available_robots",
    "build_pinocchio_model",
    "get_robot",
    "register_robot",
]
