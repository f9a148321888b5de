"""What a context taught the payload stands for: the standardisation of its target.

A run trained with ``context_supervision > 0`` (:mod:`cadelac.training`) teaches its first
:data:`PAYLOAD_CONTEXT_DIM` context entries the episode's payload point mass
``(m, m c_x, m c_y, m c_z)`` [kg, kg·m] (CoM in the EE frame), standardised over the training
windows. The run records that standardisation in ``train_results.json`` so that the payload
a taught context stands for can be recovered from the run alone (``cadelac eval -o
context=payload``, ``bench/bench_inertia.py --context payload``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadelac.errors import ConfigError, RunDirError
from cadelac.io.rundir import TRAIN_RESULTS_FILE

PAYLOAD_CONTEXT_DIM = 4
"""Context entries a taught context assigns: ``(m, m c_x, m c_y, m c_z)``."""


def point_mass(mass: np.ndarray | float, com: np.ndarray) -> np.ndarray:
    """The raw ``(m, m c_x, m c_y, m c_z)`` (..., 4) [kg, kg·m] of masses (...,) [kg] at
    centres of mass (..., 3) [m, EE frame]: what a taught context's target is made of."""
    m = np.asarray(mass, dtype=np.float64)
    return np.concatenate([m[..., None], m[..., None] * np.asarray(com)], axis=-1)


STANDARDISATION_KEY = "context_standardisation"
"""Its key holding :class:`PayloadStandardisation` (``context_supervision`` runs only)."""


@dataclass(frozen=True)
class PayloadStandardisation:
    """``p = (raw - mean) * scale`` per entry of ``(m, m c_x, m c_y, m c_z)`` [kg, kg·m].

    ``scale`` is ``1 / std`` over the training windows, 0 for an entry the training payloads
    do not vary. Written into a run's ``train_results.json`` (``context_standardisation``) so
    that the payload a taught context stands for can be recovered from the run alone.
    """

    mean: tuple[float, ...]
    scale: tuple[float, ...]

    def apply(self, raw: np.ndarray) -> np.ndarray:
        """The standardised ``p`` of raw point masses (..., 4)."""
        return (np.asarray(raw, dtype=np.float64) - np.asarray(self.mean)) * np.asarray(self.scale)

    def to_json_dict(self) -> dict[str, list[float]]:
        return {"mean": list(self.mean), "scale": list(self.scale)}

    @classmethod
    def from_run(cls, run: str | os.PathLike[str]) -> PayloadStandardisation:
        """The ``context_standardisation`` in ``run``'s ``train_results.json`` (written by
        ``cadelac train`` for ``context_supervision > 0``).

        Raises:
            ConfigError: the run has none (not taught, or trained before it was recorded).
            RunDirError: it is malformed.
        """
        path = Path(run) / TRAIN_RESULTS_FILE
        try:
            results = json.loads(path.read_text())
        except (OSError, ValueError):
            results = None
        if not isinstance(results, dict) or STANDARDISATION_KEY not in results:
            raise ConfigError(
                f"the payload context needs a run trained with context_supervision > 0; {path} "
                f"has no {STANDARDISATION_KEY} (a run trained before it was recorded writes it "
                f"on `cadelac train --run {run} --resume` with its own --epochs)"
            )
        return cls.from_json_dict(results[STANDARDISATION_KEY])

    @classmethod
    def from_json_dict(cls, d: object) -> PayloadStandardisation:
        """Raises RunDirError on anything but two lists of 4 finite numbers."""
        try:
            mean = tuple(float(x) for x in d["mean"])  # type: ignore[index]
            scale = tuple(float(x) for x in d["scale"])  # type: ignore[index]
        except (KeyError, TypeError, ValueError):
            raise RunDirError(f"context_standardisation is malformed: {d!r}") from None
        n = PAYLOAD_CONTEXT_DIM
        if len(mean) != n or len(scale) != n or not np.all(np.isfinite(mean + scale)):
            raise RunDirError(f"context_standardisation needs {n} finite means and scales")
        return cls(mean, scale)
