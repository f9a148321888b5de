"""What a scenario expands into: episodes with a reference, a duration and a payload schedule."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.errors import ConfigError
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.sim.pendulum import PendulumPayload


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
