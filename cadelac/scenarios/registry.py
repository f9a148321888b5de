"""Scenarios by name: :func:`register_scenario` adds one, :func:`make_episodes` builds the
episodes of a named scenario (cached: IK-based references take a while)."""

from __future__ import annotations

import functools
from collections.abc import Callable

from cadelac.errors import ConfigError
from cadelac.robot.spec import RobotSpec
from cadelac.scenarios.episode import EpisodeSpec, ScenarioConfig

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
