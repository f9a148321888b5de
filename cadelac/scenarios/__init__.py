"""Evaluation scenarios: what reference to track and which payload is attached when.

A scenario expands into :class:`EpisodeSpec` values (a reference, a duration and a payload
schedule); :func:`register_scenario` adds one by name and :func:`make_episodes` builds the
episodes of a named scenario. ``cadelac eval`` runs them in the simulator and ``cadelac
deploy`` tracks one of their references on a robot, so they live below both.

Registered: ``chirp`` (:mod:`~cadelac.scenarios.chirp`), ``lemniscate``
(:mod:`~cadelac.scenarios.lemniscate`), ``pick-place`` (:mod:`~cadelac.scenarios.pick_place`)
and ``swing`` (:mod:`~cadelac.scenarios.swing`).
"""

from cadelac.scenarios import chirp as _chirp  # noqa: F401  (each module registers its scenario)
from cadelac.scenarios import lemniscate as _lemniscate  # noqa: F401
from cadelac.scenarios import pick_place as _pick_place  # noqa: F401
from cadelac.scenarios import swing as _swing  # noqa: F401
from cadelac.scenarios.episode import EpisodeSpec, PayloadEvent, Reference, ScenarioConfig
from cadelac.scenarios.registry import (
    available_scenarios,
    default_mode,
    make_episodes,
    register_scenario,
)

__all__ = [
    "EpisodeSpec",
    "PayloadEvent",
    "Reference",
    "ScenarioConfig",
    "available_scenarios",
    "default_mode",
    "make_episodes",
    "register_scenario",
]
