"""Closed-loop evaluation: scenarios, the policy interface, rollouts, metrics."""

from cadelac.evaluate import mpc_policies as _mpc_policies  # noqa: F401  (registers MPC policies)
from cadelac.evaluate.policy import (
    Policy,
    PolicyContext,
    PolicyStep,
    available_policies,
    make_policy,
    register_policy,
)
from cadelac.evaluate.runner import EvalConfig, EvalOutput, evaluate
from cadelac.evaluate.scenarios import (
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
