"""Evaluation scenarios: what reference to track and which payload is attached when.

A scenario expands into :class:`EpisodeSpec` values (a reference, a duration and a payload
schedule). Scenarios are pluggable: :func:`register_scenario` adds one by name and
:func:`make_episodes` builds the episodes of a named scenario.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.errors import ConfigError
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.robot.spec import RobotSpec
from cadelac.sim.pendulum import PendulumPayload
from cadelac.trajectories.excitation import ExcitationConfig, sample_excitation


class Reference(Protocol):
    """A joint reference: ``evaluate(t (T,)) -> (q_ref, qd_ref, qdd_ref)``, each (T, nq)."""

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class PayloadEvent:
    """At ``time`` [s] the payload becomes ``payload`` (pick: a mass, drop: none)."""

    time: float
    payload: Payload


@dataclass(frozen=True)
class EpisodeSpec:
    """One evaluation episode (``pendulum``: a swinging payload, beside the rigid one)."""

    env_id: int
    traj_id: int
    seed: int
    reference: Reference
    duration: float  # [s]
    payload: Payload = NO_PAYLOAD  # attached at t = 0
    events: tuple[PayloadEvent, ...] = field(default=())
    info: dict[str, Any] = field(default_factory=dict)
    pendulum: PendulumPayload | None = None

    def payload_at(self, t: float) -> Payload:
        current = self.payload
        for ev in self.events:
            if ev.time <= t + 1e-12:
                current = ev.payload
        return current


@dataclass(frozen=True)
class ScenarioConfig:
    """Knobs shared by the scenarios (each uses the ones that apply to it)."""

    envs: int = bounded(30, ge=1, le=100_000)
    trajs: int = bounded(20, ge=1, le=10_000)
    seed: int = bounded(1, ge=0)
    duration: float | None = bounded(None, gt=0.0, le=3600.0)  # [s]; None: the scenario's own
    mass_range: tuple[float, float] = bounded((0.0, 4.0), ge=0.0, le=50.0)  # [kg]
    com_range: tuple[float, float] = bounded((-0.3, 0.3), ge=-1.0, le=1.0)  # [m]
    masses: tuple[float, ...] = bounded((0.3, 1.3, 2.3), ge=0.0, le=50.0)  # lemniscate [kg]

    def __post_init__(self) -> None:
        check_fields(self)
        if self.envs * self.trajs > 10_000_000:
            raise ConfigError(f"envs × trajs = {self.envs * self.trajs:,} episodes is too many")
        if self.mass_range[0] > self.mass_range[1]:
            raise ConfigError(f"invalid mass_range {self.mass_range}")
        if self.com_range[0] > self.com_range[1]:
            raise ConfigError(f"invalid com_range {self.com_range}")


ScenarioFactory = Callable[[RobotSpec, ScenarioConfig], list[EpisodeSpec]]
_SCENARIOS: dict[str, ScenarioFactory] = {}
_DEFAULT_MODES: dict[str, str] = {}


def register_scenario(
    name: str, mode: str = "direct"
) -> Callable[[ScenarioFactory], ScenarioFactory]:
    """Register a scenario factory; ``mode`` is how it runs when the user does not say:
    ``"robot"`` (the 1 kHz PD + feed-forward law) for the paper's robot experiments,
    ``"direct"`` (MPC torques at 50 Hz) for its simulation study."""

    def deco(fn: ScenarioFactory) -> ScenarioFactory:
        _SCENARIOS[name] = fn
        _DEFAULT_MODES[name] = mode
        return fn

    return deco


def available_scenarios() -> list[str]:
    return sorted(_SCENARIOS)


def default_mode(name: str) -> str:
    """The evaluation mode a scenario runs in by default (``direct`` for unknown names)."""
    return _DEFAULT_MODES.get(name, "direct")


def make_episodes(name: str, spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    """The episodes of scenario ``name`` (cached: IK-based references take a while)."""
    return list(_make_episodes(name, spec, config))


@functools.lru_cache(maxsize=16)
def _make_episodes(name: str, spec: RobotSpec, config: ScenarioConfig) -> tuple[EpisodeSpec, ...]:
    try:
        factory = _SCENARIOS[name]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {name!r}; available: {', '.join(available_scenarios())}"
        ) from None
    return tuple(factory(spec, config))


@register_scenario("chirp")
def chirp(spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    """Excitation references (paper eq. 8) on random unseen payloads (the simulation study)."""
    out = []
    exc = ExcitationConfig()
    duration = config.duration or exc.period
    for env in range(1, config.envs + 1):
        # A stream tagged "eval" so that equal integers never reproduce the training draws.
        env_rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(7, env)))
        mass = float(env_rng.uniform(*config.mass_range))
        com = env_rng.uniform(config.com_range[0], config.com_range[1], 3)
        payload = Payload(mass, (float(com[0]), float(com[1]), float(com[2])))
        for traj in range(config.trajs):
            ss = np.random.SeedSequence(config.seed, spawn_key=(7, env, traj + 1))
            seed = int(ss.generate_state(1)[0])
            ref = sample_excitation(spec, np.random.default_rng(seed), exc)
            out.append(EpisodeSpec(env, traj, seed, ref, duration, payload))
    return out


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


PICK_PLACE_COM = (0.0, 0.0, 0.15)  # weight hanging in a strap below the gripper [m, EE frame]
# EE offsets of the pick (P) and place (D) poses from the home pose [m].
_PICK_PLACE_POINTS = {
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
        for k, v in _PICK_PLACE_POINTS.items()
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


SWING_MASS = 2.0  # [kg]


@register_scenario("swing", mode="robot")
def swing(spec: RobotSpec, config: ScenarioConfig) -> list[EpisodeSpec]:
    """The lemniscate (paper eq. 9) with a 2 kg weight swinging below the EE (beyond the paper).

    The weight hangs on a 0.15 m passive, damped pendulum (:mod:`cadelac.sim.pendulum`), as
    the strap let it in the paper's pick-and-place: its centre of mass moves relative to the
    EE, so even a model that knows the mass sees a time-varying residual. The figure eight's
    y component (1.4 Hz, up to 1.6 g) drives the pendulum near its 1.29 Hz natural frequency;
    with the damping ratio 0.3 the strap stays below horizontal (about 1.3 rad at most under
    the LQR; with 0.1 the weight swung over the top, which a strap cannot do).
    """
    base = _make_episodes("lemniscate", spec, config)[0]
    pendulum = PendulumPayload(SWING_MASS)
    info = {"mass": SWING_MASS, "pendulum_length": pendulum.length}
    return [
        EpisodeSpec(
            1, 0, config.seed, base.reference, base.duration, NO_PAYLOAD, (), info, pendulum
        )
    ]
