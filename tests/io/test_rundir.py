"""Run directories: creation and resume, config/meta, checkpoints, metrics, JSON files."""

from __future__ import annotations

import json
import os
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from cadelac.errors import RunDirError
from cadelac.io.rundir import RunDir, diff_configs

# A class that torch.save can pickle but a weights_only load must refuse.
Hyper = namedtuple("Hyper", "lr")

CONFIG = {"train": {"lr": 1e-3, "epochs": 5, "hidden": (64, 64)}, "robot": "panda"}


def state(value: float) -> dict[str, object]:
    return {
        "model": {"w": torch.full((2, 2), value)},
        "optim": {"step": 3, "param_groups": [{"lr": 1e-3, "betas": (0.9, 0.99)}]},
        "epoch": int(value),
        "rng": torch.get_rng_state(),
        "note": None,
    }


def test_create_writes_config_and_meta(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=3, extra={"dataset_fingerprint": "ab12"})
    assert yaml.safe_load(run.config_path.read_text()) == {
        "train": {"lr": 1e-3, "epochs": 5, "hidden": [64, 64]},
        "robot": "panda",
    }
    assert run.stored_config()["train"]["hidden"] == [64, 64]
    meta = json.loads(run.meta_path.read_text())
    assert meta["seed"] == 3
    assert meta["extra"] == {"dataset_fingerprint": "ab12"}
    assert meta["packages"]["numpy"] == np.__version__
    assert meta["packages"]["torch"] == torch.__version__
    assert {"cadelac_version", "python", "platform", "created", "command"} <= set(meta)
    assert run.checkpoint_dir.is_dir()


def test_create_refuses_non_empty_dir_and_resume_reopens(tmp_path: Path) -> None:
    path = tmp_path / "run"
    RunDir.create(path, CONFIG, seed=0).append_metrics({"epoch": 0, "loss": 1.0})
    with pytest.raises(RunDirError, match="--resume"):
        RunDir.create(path, CONFIG, seed=0)
    other = {"train": {"lr": 1e-4, "epochs": 5, "hidden": (64, 64)}, "robot": "panda"}
    run = RunDir.create(path, other, seed=0, resume=True)
    # The stored config is kept; the caller decides what to do with the difference.
    assert run.stored_config()["train"]["lr"] == 1e-3
    assert diff_configs(run.stored_config(), other) == ["train.lr"]
    assert diff_configs(run.stored_config(), CONFIG) == []
    assert len(run.meta()["resumed"]) == 1
    assert len(run.read_metrics()) == 1
    # An empty directory is fine for a fresh run; nothing to resume elsewhere.
    (tmp_path / "empty").mkdir()
    RunDir.create(tmp_path / "empty", CONFIG, seed=0)
    with pytest.raises(RunDirError, match="does not exist"):
        RunDir.create(tmp_path / "nothing", CONFIG, seed=0, resume=True)


def test_open_requires_a_run_dir(tmp_path: Path) -> None:
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "config.yaml").write_text("a: 1\n")
    with pytest.raises(RunDirError, match=r"not a cadelac run directory \(missing meta\.json\)"):
        RunDir.open(tmp_path / "stuff")
    with pytest.raises(RunDirError, match="does not exist"):
        RunDir.open(tmp_path / "missing")
    RunDir.create(tmp_path / "run", CONFIG, seed=0)
    assert RunDir.open(tmp_path / "run").stored_config()["robot"] == "panda"


def test_checkpoints_last_best_and_pruning(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0, keep_last=2)
    for epoch in range(6):
        run.save_checkpoint(state(epoch), epoch, best=epoch == 1)
    # The two newest epochs stay, plus the best; older ones are pruned.
    assert run.checkpoint_epochs() == [1, 4, 5]
    assert os.readlink(run.checkpoint_dir / "last.pt") == "epoch_0005.pt"
    assert os.readlink(run.checkpoint_dir / "best.pt") == "epoch_0001.pt"
    last = run.load_checkpoint("last")
    assert last["epoch"] == 5 and torch.equal(last["model"]["w"], torch.full((2, 2), 5.0))
    assert last["optim"]["param_groups"][0]["betas"] == (0.9, 0.99)
    assert run.load_checkpoint("best")["epoch"] == 1
    assert run.load_checkpoint("epoch_0004.pt")["epoch"] == 4
    assert run.load_checkpoint(run.checkpoint_dir / "epoch_0004.pt")["epoch"] == 4
    run.save_checkpoint(state(6), 6, best=True)
    assert run.checkpoint_epochs() == [5, 6]
    assert run.load_checkpoint("best")["epoch"] == 6
    assert not [p for p in run.checkpoint_dir.iterdir() if ".tmp" in p.name]


def test_load_checkpoint_errors(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    with pytest.raises(RunDirError, match="no 'last' checkpoint"):
        run.load_checkpoint()
    # A pickle of an arbitrary object, as torch.save would write it outside RunDir.
    torch.save({"opt": Hyper(0.1)}, run.checkpoint_dir / "evil.pt")
    with pytest.raises(RunDirError, match="weights_only"):
        run.load_checkpoint("evil.pt")
    (run.checkpoint_dir / "cut.pt").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(RunDirError, match="truncated or corrupt"):
        run.load_checkpoint("cut.pt")


def test_save_checkpoint_rejects_non_tensor_state(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    with pytest.raises(RunDirError, match=r"state\['norm'\]\['mean'\] is a numpy.ndarray"):
        run.save_checkpoint({"norm": {"mean": np.zeros(3)}}, 0, best=False)
    with pytest.raises(RunDirError, match=r"numpy\.float64"):
        run.save_checkpoint({"loss": np.float64(0.5)}, 0, best=False)
    assert run.checkpoint_epochs() == []


def test_metrics_csv(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.append_metrics({"epoch": 0, "train_loss": 1.5, "val_loss": 2.0})
    run.append_metrics({"epoch": 1, "train_loss": np.float32(0.75)})
    lines = run.metrics_path.read_text().splitlines()
    assert lines[0] == "epoch,train_loss,val_loss"
    assert run.read_metrics() == [
        {"epoch": "0", "train_loss": "1.5", "val_loss": "2.0"},
        {"epoch": "1", "train_loss": "0.75", "val_loss": ""},
    ]
    with pytest.raises(RunDirError, match="lr"):
        run.append_metrics({"epoch": 2, "lr": 0.1})
    # A reopened run appends under the same header.
    RunDir.open(run.path).append_metrics({"epoch": 2, "val_loss": 1.0})
    assert len(run.read_metrics()) == 3


def test_json_files(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.write_json("eval/results.json", {"rmse": np.float64(0.1), "per_joint": np.arange(3)})
    assert run.read_json("eval/results.json") == {"rmse": 0.1, "per_joint": [0, 1, 2]}
    with pytest.raises(RunDirError, match="inside the run directory"):
        run.write_json("../escape.json", {})
    with pytest.raises(RunDirError, match="does not exist"):
        run.read_json("missing.json")


def test_checkpoint_aliases_fall_back_to_copies(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_symlinks(*args: object, **kwargs: object) -> None:
        raise OSError("symlinks not supported")

    monkeypatch.setattr(os, "symlink", no_symlinks)
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0, keep_last=1)
    run.save_checkpoint(state(0), 0, best=True)
    run.save_checkpoint(state(1), 1, best=False)
    assert not (run.checkpoint_dir / "last.pt").is_symlink()
    # best.pt is an independent copy, so epoch 0 may be pruned without losing it.
    assert run.checkpoint_epochs() == [1]
    assert run.load_checkpoint("best")["epoch"] == 0
    assert run.load_checkpoint("last")["epoch"] == 1
