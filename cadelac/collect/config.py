"""Configuration of ``cadelac collect`` (the paper's data-collection table by default).

Every key can be given in a YAML file (``--config``) or on the command line; the CLI merges
them as defaults < file < flags, and :func:`CollectConfig.from_dict` validates the result
before any work starts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cadelac.collect.lqr import LQRConfig
from cadelac.errors import ConfigError
from cadelac.robot.spec import available_robots
from cadelac.sim.world import SimConfig
from cadelac.trajectories.excitation import ExcitationConfig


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
        sim, excitation, lqr: sub-configurations.
    """

    robot: str = "panda"
    envs: int = 100
    include_unloaded: bool = True
    trajs: int = 20
    duration: float = 10.0
    seed: int = 0
    mass_range: tuple[float, float] = (0.0, 4.0)
    com_range: tuple[float, float] = (-0.3, 0.3)
    val_fraction: float = 0.1
    sim: SimConfig = field(default_factory=SimConfig)
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    lqr: LQRConfig = field(default_factory=LQRConfig)

    def __post_init__(self) -> None:
        if self.robot not in available_robots():
            raise ConfigError(
                f"unknown robot {self.robot!r}; available: {', '.join(available_robots())}"
            )
        if self.envs < 0 or (self.envs == 0 and not self.include_unloaded):
            raise ConfigError("envs must be >= 1 (or 0 with the unloaded environment)")
        if self.trajs < 1:
            raise ConfigError(f"trajs must be >= 1, got {self.trajs}")
        if not self.duration > 0:
            raise ConfigError(f"duration must be > 0 s, got {self.duration}")
        if self.samples_per_episode < 2:
            raise ConfigError(
                f"duration {self.duration} s holds fewer than 2 samples at "
                f"dt = {self.sim.control_dt} s"
            )
        if self.seed < 0:
            raise ConfigError("seed must be >= 0")
        lo, hi = self.mass_range
        if lo < 0:
            raise ConfigError(f"payload mass must be >= 0 kg, got mass_range {self.mass_range}")
        if lo > hi:
            raise ConfigError(f"mass_range is inverted: {self.mass_range}")
        if self.com_range[0] > self.com_range[1]:
            raise ConfigError(f"com_range is inverted: {self.com_range}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError("val_fraction must be in [0, 1)")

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
        data = dict(data)
        subs = {"sim": SimConfig, "excitation": ExcitationConfig, "lqr": LQRConfig}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown collect config keys: {', '.join(sorted(unknown))}")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in subs:
                sub_cls = subs[key]
                if isinstance(value, sub_cls):
                    kwargs[key] = value
                    continue
                if not isinstance(value, dict):
                    raise ConfigError(f"collect config '{key}' must be a mapping")
                sub_known = {f.name for f in dataclasses.fields(sub_cls)}
                bad = set(value) - sub_known
                if bad:
                    raise ConfigError(f"unknown keys in '{key}': {', '.join(sorted(bad))}")
                kwargs[key] = sub_cls(**{k: _tuple(v) for k, v in value.items()})
            else:
                kwargs[key] = _tuple(value)
        try:
            return cls(**kwargs)
        except TypeError as exc:
            raise ConfigError(f"invalid collect config: {exc}") from None


def _tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v
