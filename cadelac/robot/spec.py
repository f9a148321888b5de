"""Robot specifications: kinematic description, limits and the end-effector frame.

A :class:`RobotSpec` is a frozen value object. New arms are added with :func:`register_robot`
and built by name with :func:`get_robot`, so every command can take ``--robot NAME``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cadelac.errors import UnknownRobotError
from cadelac.robot.joints import JointDynamics


def _as_array(x: tuple[float, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class RobotSpec:
    """Everything that identifies a torque-controlled serial arm.

    Attributes:
        name: registry name (``"panda"``).
        urdf_path: URDF file of the arm.
        joint_names: the actuated joints, in order; all other joints are locked.
        ee_frame: frame used as end-effector (payload attachment, EE metrics) [URDF frame].
        q_min, q_max: joint position limits, shape (nq,) [rad].
        qd_max: joint velocity limits (symmetric), shape (nq,) [rad/s].
        tau_max: joint torque limits (symmetric), shape (nq,) [N·m].
        q0: nominal home configuration, shape (nq,) [rad].
        locked_joints: URDF joints held at zero (e.g. the fingers).
        joints: identified armature, damping and friction per joint
            (:mod:`cadelac.robot.joints`); ``None``: ideal joints.
    """

    name: str
    urdf_path: Path
    joint_names: tuple[str, ...]
    ee_frame: str
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    qd_max: tuple[float, ...]
    tau_max: tuple[float, ...]
    q0: tuple[float, ...]
    locked_joints: tuple[str, ...] = field(default_factory=tuple)
    joints: JointDynamics | None = None

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if self.joints is not None:
            self.joints.check_joints(n, self.name)
        for attr in ("q_min", "q_max", "qd_max", "tau_max", "q0"):
            if len(getattr(self, attr)) != n:
                raise ValueError(
                    f"{self.name}: {attr} has {len(getattr(self, attr))} entries, expected {n}"
                )
        if np.any(np.asarray(self.q_min) >= np.asarray(self.q_max)):
            raise ValueError(f"{self.name}: q_min must be below q_max")

    @property
    def nq(self) -> int:
        return len(self.joint_names)

    @property
    def q_lower(self) -> np.ndarray:
        return _as_array(self.q_min)

    @property
    def q_upper(self) -> np.ndarray:
        return _as_array(self.q_max)

    @property
    def qd_limit(self) -> np.ndarray:
        return _as_array(self.qd_max)

    @property
    def tau_limit(self) -> np.ndarray:
        return _as_array(self.tau_max)

    @property
    def q_home(self) -> np.ndarray:
        return _as_array(self.q0)

    @property
    def joint_dynamics(self) -> JointDynamics:
        """The identified joint model, or ideal joints when the spec has none."""
        return self.joints if self.joints is not None else JointDynamics.ideal(self.nq)


_REGISTRY: dict[str, Callable[[], RobotSpec]] = {}


def register_robot(name: str) -> Callable[[Callable[[], RobotSpec]], Callable[[], RobotSpec]]:
    """Decorator registering a zero-argument factory of a :class:`RobotSpec`."""

    def deco(factory: Callable[[], RobotSpec]) -> Callable[[], RobotSpec]:
        _REGISTRY[name] = factory
        return factory

    return deco


def available_robots() -> list[str]:
    return sorted(_REGISTRY)


def get_robot(name: str) -> RobotSpec:
    """Build the spec of a registered robot; raises :class:`UnknownRobotError` otherwise."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise UnknownRobotError(
            f"unknown robot {name!r}; available: {', '.join(available_robots())}"
        ) from None
    return factory()
