"""Training of the context-aware residual DeLaN (Algorithm 1): config, data, noise, loop."""

from cadelac.training.config import PRESETS, NoiseConfig, TrainConfig, resolve_config
from cadelac.training.data import TrainingData, WindowBatch, WindowSet, load_training_data
from cadelac.training.entry import train_from_cli
from cadelac.training.loop import (
    EpochStats,
    TrainCallbacks,
    TrainingDivergedError,
    TrainResult,
    train,
)

__all__ = [
    "PRESETS",
    "EpochStats",
    "NoiseConfig",
    "TrainCallbacks",
    "TrainConfig",
    "TrainResult",
    "TrainingData",
    "TrainingDivergedError",
    "WindowBatch",
    "WindowSet",
    "load_training_data",
    "resolve_config",
    "train",
    "train_from_cli",
]
