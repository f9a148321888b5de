"""A full disk while training or evaluating: one line naming the file, nothing half-written.

The writes fail through a patched ``os.fsync`` (what ENOSPC looks like once the page cache
is flushed), so the tests run anywhere; the dataset writers have a real tmpfs test of their
own (``tests/io/test_dataset_validation.py``).
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest
import torch

import cadelac.evaluate.runner as eval_runner
import cadelac.io.rundir as rundir
from cadelac.errors import RunDirError
from cadelac.io.rundir import RunDir

CONFIG = {"model": {"hidden": [8]}, "lr": 1e-3}


def _no_space(_fd: int) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _stray_temps(d: Path) -> list[str]:
    return [p.name for p in d.rglob("*") if ".tmp" in p.name]


def test_checkpoint_on_a_full_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.save_checkpoint({"w": torch.ones(3)}, 0, best=True)
    monkeypatch.setattr(rundir.os, "fsync", _no_space)
    with pytest.raises(RunDirError) as info:
        run.save_checkpoint({"w": torch.zeros(3)}, 1, best=True)
    msg = str(info.value)
    assert "epoch_0001.pt: cannot write: No space left on device (errno 28)" in msg
    assert "\n" not in msg
    monkeypatch.undo()
    assert _stray_temps(run.path) == []
    # The last good checkpoint is untouched and still what last/best point at.
    state = run.load_checkpoint("last")
    assert torch.equal(state["w"], torch.ones(3))
    assert run.checkpoint_epochs() == [0]


def test_metrics_row_on_a_full_disk_leaves_whole_rows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.append_metrics({"epoch": 0, "loss": 1.0})
    before = run.metrics_path.read_bytes()
    monkeypatch.setattr(rundir.os, "fsync", _no_space)
    with pytest.raises(RunDirError, match=r"metrics\.csv: cannot write: No space left"):
        run.append_metrics({"epoch": 1, "loss": 0.5})
    monkeypatch.undo()
    assert run.metrics_path.read_bytes() == before  # no half row
    run.append_metrics({"epoch": 1, "loss": 0.5})  # and it works once there is room
    assert [r["epoch"] for r in run.read_metrics()] == ["0", "1"]


def test_json_and_eval_results_on_a_full_disk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    monkeypatch.setattr(rundir.os, "fsync", _no_space)
    with pytest.raises(RunDirError, match=r"train_results\.json: cannot write"):
        run.write_json("train_results.json", {"a": 1})
    target = tmp_path / "metrics.csv"
    target.write_text("old")
    with pytest.raises(RunDirError, match=r"metrics\.csv: cannot write: No space"):
        eval_runner._write_csv(target, [], ["joint1"])
    assert target.read_text() == "old"
    assert _stray_temps(tmp_path) == []
