"""Data collection: excitation references tracked by an LQR in the simulator."""

from cadelac.collect.config import CollectConfig
from cadelac.collect.runner import CollectSummary, EnvResult, collect, collect_env

__all__ = [
    "CollectConfig",
    "CollectSummary",
    "EnvResult",
    "collect",
    "collect_env",
]
