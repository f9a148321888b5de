"""Closed-loop evaluation in the simulator: rollouts and the parallel, resumable runner.

The policies (:mod:`cadelac.policies`) and scenarios (:mod:`cadelac.scenarios`) it runs
live below it, shared with ``cadelac deploy``; their public names are exported here too.
"""

from cadelac.evaluate.runner import EvalConfig, EvalOutput, evaluate
from cadelac.policies import (
    Policy,
    PolicyContext,
    PolicyStep,
    available_policies,
    make_policy,
    register_policy,
)
from cadelac.scenarios import (
    EpisodeSpec,
    PayloadEvent,
    ScenarioConfig,
    available_scenarios,
    make_episodes,
    register_scenario,
)

__all__ = [
    "EpisodeSpec",
    "EvalConfig",
    "EvalOutput",
    "PayloadEvent",
    "Policy",
    "PolicyContext",
    "PolicyStep",
    "ScenarioConfig",
    "available_policies",
    "available_scenarios",
    "evaluate",
    "make_episodes",
    "make_policy",
    "register_policy",
    "register_scenario",
]
