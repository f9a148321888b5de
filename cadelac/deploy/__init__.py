"""Deploy a controller on a robot: the paper's 1 kHz law with a 50 Hz MPC feed-forward.

``hardware_torque`` (the law, from :mod:`cadelac.policies.law`), robot backends behind
:class:`Robot` (``sim``, ``pylibfranka``, ``franky``, ``panda-py``), the
feed-forward worker, the safety layer, the loop and :func:`deploy`, which runs it all and
writes the logs.
"""

from cadelac.deploy.loop import LoopConfig, LoopResult, run_loop
from cadelac.deploy.robots import JointCommand, Robot, RobotError, RobotState, make_robot
from cadelac.deploy.runner import DeployAborted, DeployConfig, DeployOutput, deploy
from cadelac.deploy.safety import SafetyConfig
from cadelac.policies.law import PAPER_KD, PAPER_KP, hardware_torque

__all__ = [
    "PAPER_KD",
    "PAPER_KP",
    "DeployAborted",
    "DeployConfig",
    "DeployOutput",
    "JointCommand",
    "LoopConfig",
    "LoopResult",
    "Robot",
    "RobotError",
    "RobotState",
    "SafetyConfig",
    "deploy",
    "hardware_torque",
    "make_robot",
    "run_loop",
]
