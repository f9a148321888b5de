"""Configuration of ``cadelac collect`` (the paper's data-collection table by default).

Every key can be given in a YAML file (``--config``) or on the command line; the CLI merges
them as defaults < file < flags, and :func:`CollectConfig.from_dict` validates the result
before any work starts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cadelac.config import bounded, check_fields, from_mapping
from cadelac.control.lqr import LQRConfig
from cadelac.errors import ConfigError
from cadelac.robot.spec import available_robots, get_robot
from cadelac.sim.world import SimConfig
from cadelac.trajectories.excitation import ExcitationConfig

# Upper bounds that keep a typo (``--envs 1000000000``) from starting a run that never ends;
# each is ~1000x the paper's setting.
MAX_ENVS = 100_000
MAX_TRAJS = 10_000
MAX_DURATION = 3600.0  # [s]
MAX_SAMPLES = 200_000_000
MAX_DITHER = 100.0  # [N·m], above every joint's torque limit


@dataclass(frozen=True)
class CollectConfig:
    """What to collect.

    Attributes:
        robot: registry name of the arm.
        envs: number of random payload environments.
        include_unloaded: add the arm without payload as environment 0.
        trajs: trajectories per environment.
        duration: length of each trajectory [s].
        seed: master seed; every environment derives its own stream from it.
        mass_range: payload mass bounds [kg].
        com_range: per-axis bounds of the payload CoM in the EE frame [m].
        val_fraction: share of payload environments held out for validation.
        torque_dither: per-joint standard deviation [N·m] of a white Gaussian torque added
            to the LQR's command at every control step (held for the step, before the
            clamp): persistent excitation, as in system identification. ``()`` (the
            default, the paper) adds none; else one value per joint. Why: along a smooth
            reference the next acceleration is nearly the last one, so the context can carry
            the payload's inertial torque ``ΔH qdd`` as a bias, and what is new in each
            measured ``qdd`` is as much sensor noise (no torque) as motion
            (``bench/bench_identifiability.py``); the fit then shrinks ``H~`` towards zero
            (``bench/bench_inertia.py``). A dither's acceleration is new at every step, so
            only ``H~ qdd`` can explain its torque. Measured (README, "Persistent
            excitation"): 4 N·m on joints 1-4 and 0.6 N·m on 5-7 multiply the learned
            inertia share 3-13x, without better tracking; not a default.
        sim, excitation, lqr: sub-configurations.
    """

    robot: str = "panda"
    envs: int = bounded(100, ge=0, le=MAX_ENVS)
    include_unloaded: bool = True
    trajs: int = bounded(20, ge=1, le=MAX_TRAJS)
    duration: float = bounded(10.0, gt=0.0, le=MAX_DURATION)
    seed: int = bounded(0, ge=0)
    mass_range: tuple[float, float] = bounded((0.0, 4.0), ge=0.0, le=50.0)
    com_range: tuple[float, float] = bounded((-0.3, 0.3), ge=-1.0, le=1.0)
    val_fraction: float = bounded(0.1, ge=0.0, lt=1.0)
    torque_dither: tuple[float, ...] = bounded((), ge=0.0, le=MAX_DITHER)
    sim: SimConfig = field(default_factory=SimConfig)
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    lqr: LQRConfig = field(default_factory=LQRConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.robot not in available_robots():
            raise ConfigError(
                f"unknown robot {self.robot!r}; available: {', '.join(available_robots())}"
            )
        if self.envs == 0 and not self.include_unloaded:
            raise ConfigError("envs must be >= 1 (or 0 with the unloaded environment)")
        if self.samples_per_episode < 2:
            raise ConfigError(
                f"duration {self.duration} s holds fewer than 2 samples at "
                f"dt = {self.sim.control_dt} s"
            )
        if self.mass_range[0] > self.mass_range[1]:
            raise ConfigError(f"mass_range is inverted: {self.mass_range}")
        if self.com_range[0] > self.com_range[1]:
            raise ConfigError(f"com_range is inverted: {self.com_range}")
        nq = len(get_robot(self.robot).joint_names)
        if self.torque_dither and len(self.torque_dither) != nq:
            raise ConfigError(
                f"torque_dither needs one value per joint ({nq} for {self.robot}), got "
                f"{len(self.torque_dither)}: {list(self.torque_dither)}"
            )
        if self.total_samples > MAX_SAMPLES:
            raise ConfigError(
                f"{len(self.env_ids)} environments × {self.trajs} trajectories × "
                f"{self.samples_per_episode} samples = {self.total_samples:,} samples, more "
                f"than the {MAX_SAMPLES:,} a collection may hold (the paper's is 1.01 M)"
            )

    @property
    def samples_per_episode(self) -> int:
        return round(self.duration / self.sim.control_dt)

    @property
    def env_ids(self) -> list[int]:
        """Environment ids: 0 is the unloaded arm (when included), 1..envs carry payloads."""
        first = 0 if self.include_unloaded else 1
        return list(range(first, self.envs + 1))

    @property
    def total_samples(self) -> int:
        return len(self.env_ids) * self.trajs * self.samples_per_episode

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CollectConfig:
        """Build and validate from nested plain data (YAML/JSON); unknown keys are refused."""
        return from_mapping(cls, data, "collect")
