"""The evaluation must not replay the training data: refuse a seed equal to the dataset's."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from cadelac.errors import ConfigError, RunDirError


def dataset_seed_of_run(run_dir: Path) -> int | None:
    """The seed of the dataset a run was trained on, if the run directory records it.

    Looked up as ``dataset_seed`` in ``config.yaml`` or ``meta.json``, else read from the
    dataset file that ``meta.json`` names (``dataset``) when it is still there.
    """
    records: list[dict] = []
    cfg_path, meta_path = run_dir / "config.yaml", run_dir / "meta.json"
    if cfg_path.is_file():
        try:
            records.append(yaml.safe_load(cfg_path.read_text()) or {})
        except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
            problem = getattr(exc, "problem", None) or exc.__class__.__name__
            raise RunDirError(f"{cfg_path} is not a readable YAML config ({problem})") from None
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except ValueError:
            meta = {}
        records.append(meta)
        records.append(meta.get("extra") or {})
    for rec in records:
        if isinstance(rec, dict) and "dataset_seed" in rec:
            seed = rec["dataset_seed"]
            if isinstance(seed, bool) or not isinstance(seed, int):
                raise RunDirError(f"{run_dir}: dataset_seed must be an integer, got {seed!r}")
            return seed
    for rec in records:
        data = rec.get("dataset") if isinstance(rec, dict) else None
        if isinstance(data, str) and Path(data).is_file():
            from cadelac.io import validate_dataset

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
