"""``train_from_cli``: the library entry point behind ``cadelac train`` (and the demo).

Resolves a :class:`~cadelac.training.config.TrainConfig` from a preset, an optional YAML
mapping and flags (or, when resuming, from the run's stored config), and runs
:func:`cadelac.training.loop.train`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from cadelac.training.config import TrainConfig, resolve_config
from cadelac.training.loop import TrainCallbacks, TrainResult, train


def train_from_cli(
    data: str | os.PathLike[str],
    run: str | os.PathLike[str],
    preset: str = "paper",
    epochs: int | None = None,
    config: dict[str, Any] | None = None,
    resume: bool = False,
    callbacks: TrainCallbacks | None = None,
) -> TrainResult:
    """Resolve the config (preset < ``config`` mapping < ``epochs``) and train.

    Args:
        data: collected HDF5 dataset.
        run: run directory to create (or resume).
        preset: ``"paper"``, ``"quick"`` or ``"smoke"``.
        epochs: overrides the preset's epoch count.
        config: overrides as a nested mapping (the contents of ``--config FILE``).
        resume: continue the run in ``run`` from its last checkpoint; its stored config is
            then the base (``preset`` is ignored) and ``config``/``epochs`` apply on top. A
            run stopped before its first checkpoint starts over from its stored config.
    """
    if resume and (Path(run) / "config.yaml").is_file():
        # The stored config is the base of a resumed run, whatever the preset says. Read
        # without requiring meta.json: a run killed while being created lacks it, and the
        # training loop starts such a run over (nothing was trained).
        from cadelac.io.rundir import read_config_file
        from cadelac.training.config import merge_config

        stored = read_config_file(Path(run) / "config.yaml")
        merged = merge_config(stored, dict(config or {}))
        if epochs is not None:
            merged["epochs"] = int(epochs)
        cfg = TrainConfig.from_dict(merged)
    else:
        cfg = resolve_config(preset, config, epochs)
    return train(Path(data), Path(run), cfg, resume=resume, callbacks=callbacks)
