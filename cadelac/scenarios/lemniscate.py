"""``lemniscate``: the high-speed figure eight of the end-effector (paper eq. 9)."""

from __future__ import annotations

import numpy as np

from cadelac.robot.payload import Payload
from cadelac.robot.spec import RobotSpec
from cadelac.scenarios.episode import EpisodeSpec, ScenarioConfig
from cadelac.scenarios.registry import register_scenario


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)


LEMNISCATE_FREQ = 0.7  # f_I [Hz]
LEMNISCATE_A1 = 0.40  # [m]
LEMNISCATE_A2 = 0.15  # [m]
LEMNISCATE_RAMP = 1.0  # amplitude ramp-in from rest [s]
LEMNISCATE_COM = (0.0, 0.0, 0.05)  # weight in its holder, below the flange [m, EE frame]
# Start pose [rad]: the home posture moved forward, the flange still facing down, with the EE
# at (0.50, 0, 0.55) m (home: (0.31, 0, 0.59) m). At the home pose the figure eight needs up
# to [2.52, 1.88, 2.84, 2.01, 0.94, 1.24, 0] rad/s, beyond the 2 rad/s the training data
# covers and the hardware's limits; from here the longer lever arm brings the peaks to
# [1.73, 1.49, 1.74, 1.67, 0.29, 0.95, 0] rad/s (Panda), the shape of the paper's
# [2.0, 2.22, 1.99, 1.3, 0.37, 0.95, 0]. Chosen from a grid of tool-down start positions
# (x 0.40-0.60 m, z 0.35-0.65 m) as the one with the most room below 2 rad/s that keeps
# 0.15 rad from every joint limit.
LEMNISCATE_Q0 = (0.0, -0.196, 0.0, -1.984, 0.0, 1.788, 0.785398)


@register_scenario("lemniscate", mode="robot")
def lemniscate(spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    """High-speed figure eight of the end-effector (paper eq. 9) in the robot's y-z plane.

    ``p(t) = p_0 + r(t) [0, a_1 sin(ωt) cos(ωt), a_2 sin(ωt)]``, ``ω = 2π f_I``, with the
    amplitude ``r`` ramped from 0 to 1 over the first second so the arm starts at rest;
    joint references by damped-least-squares IK of the position at 100 Hz from
    :data:`LEMNISCATE_Q0` (the null space keeps that posture, so joint 7 stays still, as in
    the paper's experiment), and velocities/accelerations from a clamped cubic spline
    through them.
    """
    from cadelac.robot.nominal import NominalModel
    from cadelac.trajectories.ik import solve_ik_path
    from cadelac.trajectories.sampled import SplineReference

    duration = config.duration or 3.0 / LEMNISCATE_FREQ + LEMNISCATE_RAMP
    nominal = NominalModel(spec)
    q0 = np.array(LEMNISCATE_Q0)
    pose0 = nominal.ee_pose(q0)
    t = np.arange(0.0, duration + 0.5 + 1e-9, 0.01)
    w = 2.0 * np.pi * LEMNISCATE_FREQ
    r = _smoothstep(t / LEMNISCATE_RAMP)
    path = np.tile(pose0.position, (t.size, 1))
    path[:, 1] += r * LEMNISCATE_A1 * np.sin(w * t) * np.cos(w * t)
    path[:, 2] += r * LEMNISCATE_A2 * np.sin(w * t)
    q_path = solve_ik_path(nominal, path, pose0.rotation, q0, orientation=False)
    ref = SplineReference(t, q_path)
    episodes = []
    for i, mass in enumerate(config.masses):
        payload = Payload(float(mass), LEMNISCATE_COM)
        episodes.append(
            EpisodeSpec(i + 1, 0, config.seed, ref, duration, payload, info={"mass": mass})
        )
    return episodes
