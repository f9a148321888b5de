"""The evaluation must not replay the training data: refuse a seed equal to the dataset's."""

from __future__ import annotations

from pathlib import Path

import yaml

from cadelac.errors import ConfigError


def dataset_seed_of_run(run_dir: Path) -> int | None:
    """The seed of the dataset a run was trained on, if the run directory records it."""
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        return None
    cfg = yaml.safe_load(cfg_path.read_text()) or {}
    for key in ("dataset_seed",):
        if key in cfg:
            return int(cfg[key])
    data = cfg.get("data") or cfg.get("dataset")
    if isinstance(data, str) and Path(data).is_file():
        from cadelac.io.dataset import validate_dataset

        return validate_dataset(data).seed
    return None


def check_eval_seed(config: object) -> None:
    run_dir = getattr(config, "run_dir", None)
    seed = getattr(getattr(config, "scenario_config"), "seed")  # noqa: B009
    if run_dir is None:
        return
    data_seed = dataset_seed_of_run(Path(run_dir))
    if data_seed is not None and data_seed == seed:
        raise ConfigError(
            f"evaluation seed {seed} equals the training dataset's seed; pick another --seed "
            "so that the evaluation payloads and trajectories are unseen"
        )
