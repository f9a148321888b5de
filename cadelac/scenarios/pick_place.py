"""``pick-place``: two pick-and-place phases in 26 s with four payload changes (paper)."""

from __future__ import annotations

import numpy as np

from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec
from cadelac.scenarios.episode import EpisodeSpec, PayloadEvent, ScenarioConfig
from cadelac.scenarios.registry import register_scenario

PICK_PLACE_COM = (0.0, 0.0, 0.15)  # weight hanging in a strap below the gripper [m, EE frame]
# EE offsets of the pick (P) and place (D) poses from the home pose [m].
PICK_PLACE_POINTS = {
    "P1": (0.10, -0.30, -0.25),
    "D1": (0.10, 0.30, -0.25),
    "P2": (-0.05, 0.35, -0.20),
    "D2": (0.05, -0.35, -0.20),
}


@register_scenario("pick-place", mode="robot")
def pick_place(spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    """Two pick-and-place phases in 26 s; the payload changes four times.

    Timeline [s]: 0–3.5 move home→P1; 3.5–6.5 wait at P1, 3 kg picked at 5.0; 6.5–10 fast
    move P1→D1; 10–13 wait, dropped at 11.5; 13–16.5 move D1→P2; 16.5–19.5 wait, 2 kg picked
    at 18.0; 19.5–23 move P2→D2; 23–26 wait, dropped at 24.5. Moves are minimum-jerk in joint
    space between IK solutions of the poses (orientation held): 14 s of motion, 12 s of waits.
    """
    from cadelac.robot.nominal import NominalModel
    from cadelac.trajectories.ik import solve_ik
    from cadelac.trajectories.sampled import MinJerkSegments

    nominal = NominalModel(spec)
    q0 = spec.q_home.copy()
    pose0 = nominal.ee_pose(q0)
    qs = {
        k: solve_ik(nominal, pose0.position + np.asarray(v), pose0.rotation, q0)
        for k, v in PICK_PLACE_POINTS.items()
    }
    segments = [
        (0.0, 3.5, q0, qs["P1"]),
        (6.5, 10.0, qs["P1"], qs["D1"]),
        (13.0, 16.5, qs["D1"], qs["P2"]),
        (19.5, 23.0, qs["P2"], qs["D2"]),
    ]
    ref = MinJerkSegments(segments)
    events = (
        PayloadEvent(5.0, Payload(3.0, PICK_PLACE_COM)),
        PayloadEvent(11.5, NO_PAYLOAD),
        PayloadEvent(18.0, Payload(2.0, PICK_PLACE_COM)),
        PayloadEvent(24.5, NO_PAYLOAD),
    )
    duration = config.duration or 26.0
    return [EpisodeSpec(1, 0, config.seed, ref, duration, NO_PAYLOAD, events)]
