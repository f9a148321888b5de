"""Run directories after faults: leftovers of a run killed before its first checkpoint, torn
or missing metrics rows, missing checkpoint links, damaged ``config.yaml``/``meta.json``,
and error messages that name what the directory holds."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from cadelac.errors import RunDirError
from cadelac.io.rundir import RunDir, is_untrained, read_config_file

CONFIG = {"train": {"lr": 1e-3, "epochs": 5}, "robot": "panda"}


def _state(value: float) -> dict[str, object]:
    return {"w": torch.full((2,), value), "epoch": int(value)}


def _leftover(path: Path) -> Path:
    """What a run killed between RunDir.create and its first checkpoint leaves."""
    RunDir.create(path, CONFIG, seed=0)
    (path / "checkpoints" / ".epoch_0001.pt.tmp-4242").write_bytes(b"torn")
    (path / ".meta.json.tmp-4242").write_text("{")
    return path


def test_untrained_leftovers_are_recognised_and_nothing_else(tmp_path: Path) -> None:
    assert is_untrained(_leftover(tmp_path / "left"))
    only_config = tmp_path / "only_config"  # killed before meta.json
    only_config.mkdir()
    (only_config / "config.yaml").write_text("a: 1\n")
    assert is_untrained(only_config)
    (tmp_path / "empty").mkdir()
    assert not is_untrained(tmp_path / "empty")
    assert not is_untrained(tmp_path / "missing")
    trained = RunDir.create(tmp_path / "trained", CONFIG, seed=0)
    trained.save_checkpoint(_state(1), 1, best=True)
    assert not is_untrained(trained.path)
    rows = RunDir.create(tmp_path / "rows", CONFIG, seed=0)
    rows.append_metrics({"epoch": 1, "loss": 0.5})
    assert not is_untrained(rows.path)
    foreign = _leftover(tmp_path / "foreign")
    (foreign / "notes.txt").write_text("mine")
    assert not is_untrained(foreign)


def test_a_fresh_run_reuses_an_untrained_leftover_and_clears_its_temporaries(
    tmp_path: Path,
) -> None:
    path = _leftover(tmp_path / "run")
    run = RunDir.create(path, {"other": 1}, seed=7)
    assert run.stored_config() == {"other": 1} and run.meta()["seed"] == 7
    assert not list(path.rglob(".*tmp-*"))


def test_a_fresh_run_is_refused_where_work_exists_with_what_it_is(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.save_checkpoint(_state(1), 1, best=True)
    run.save_checkpoint(_state(2), 2, best=False)
    with pytest.raises(RunDirError, match=r"trained run \(checkpoints up to epoch 2\).*--resume"):
        RunDir.create(run.path, CONFIG, seed=0)
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    with pytest.raises(RunDirError, match=r"\(notes\.txt\), and it is not a cadelac run"):
        RunDir.create(tmp_path / "foreign", CONFIG, seed=0)
    assert (tmp_path / "foreign" / "notes.txt").read_text() == "mine"


def test_reconcile_metrics_drops_torn_and_later_rows_and_restores_the_missing_one(
    tmp_path: Path,
) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    for e in (1, 2, 3):
        run.append_metrics({"epoch": e, "loss": 1.0 / e})
    with open(run.metrics_path, "a") as fh:
        fh.write("4,0.2")  # torn by a kill: no newline
    assert run.reconcile_metrics(2, {"epoch": 2, "loss": 0.5})
    assert [r["epoch"] for r in run.read_metrics()] == ["1", "2"]
    # The checkpoint of epoch 3 was written, its row was not: the checkpoint's copy is used.
    assert run.reconcile_metrics(3, {"epoch": 3, "loss": 0.25})
    assert run.read_metrics()[-1] == {"epoch": "3", "loss": "0.25"}
    assert not run.reconcile_metrics(3, {"epoch": 3, "loss": 0.25})  # consistent: unchanged
    fresh = RunDir.create(tmp_path / "fresh", CONFIG, seed=0)  # no metrics.csv yet
    assert fresh.reconcile_metrics(1, {"epoch": 1, "loss": 2.0})
    assert fresh.read_metrics() == [{"epoch": "1", "loss": "2.0"}]


def test_missing_links_are_restored_from_the_complete_checkpoint_files(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.save_checkpoint(_state(1), 1, best=True)
    run.save_checkpoint(_state(2), 2, best=False)
    for alias in ("last.pt", "best.pt"):
        (run.checkpoint_dir / alias).unlink()
    assert run.repair_links(best_epoch=1) == ["last", "best"]
    assert os.readlink(run.checkpoint_dir / "last.pt") == "epoch_0002.pt"
    assert os.readlink(run.checkpoint_dir / "best.pt") == "epoch_0001.pt"
    assert run.repair_links(best_epoch=1) == []


def test_an_interrupted_checkpoint_never_replaces_an_epoch_file(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.save_checkpoint(_state(1), 1, best=True)
    epoch1 = run.epoch_checkpoint_path(1).read_bytes()
    run.save_checkpoint(_state(9), 1, best=False, interrupted=True)
    assert run.epoch_checkpoint_path(1).read_bytes() == epoch1
    assert run.load_checkpoint("last")["epoch"] == 9
    assert run.load_checkpoint("best")["epoch"] == 1
    run.save_checkpoint(_state(2), 2, best=False)  # last moves on: the interrupted one goes
    assert not (run.checkpoint_dir / "interrupted.pt").exists()
    with pytest.raises(RunDirError, match="cannot be the best"):
        run.save_checkpoint(_state(3), 3, best=True, interrupted=True)


def test_checkpoint_errors_name_what_the_directory_holds(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    with pytest.raises(RunDirError, match="holds no checkpoint: training stopped before"):
        run.load_checkpoint("best")
    run.save_checkpoint(_state(1), 1, best=False)
    run.save_checkpoint(_state(2), 2, best=False)
    with pytest.raises(RunDirError, match=r"no 'best' checkpoint.*epoch checkpoints 1, 2"):
        run.load_checkpoint("best")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("model: [1, 2\n", r"not a valid run config: .*\(line \d+, column \d+\)"),
        ("a: 1\n  b: 2\n", "not a valid run config"),
        ("!!python/object/apply:os.system ['touch PWNED']\n", "python/object/apply:os.system"),
        ("- 1\n- 2\n", "must hold a mapping of config keys, got a list"),
        ("just a string\n", "got a str"),
        ("1: a\n", "config keys must be strings"),
        (b"\xff\xfe\x00".decode("latin-1"), "cannot read|not a valid"),
    ],
)
def test_a_damaged_config_is_one_line_naming_the_file(
    tmp_path: Path, text: str, message: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.config_path.write_text(text, encoding="latin-1")
    for read in (lambda: read_config_file(run.config_path), lambda: RunDir.open(run.path)):
        with pytest.raises(RunDirError, match=message) as info:
            read()
        assert "\n" not in str(info.value) and str(run.config_path) in str(info.value)
    assert not (tmp_path / "PWNED").exists()


def test_a_damaged_meta_is_refused_on_open(tmp_path: Path) -> None:
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.meta_path.write_text(json.dumps([1, 2]))
    with pytest.raises(RunDirError, match="must hold a JSON object, got a list"):
        RunDir.open(run.path)
    run.meta_path.write_text("{")
    with pytest.raises(RunDirError, match="unreadable JSON"):
        RunDir.open(run.path)


@pytest.mark.parametrize("command", ["eval", "deploy"])
def test_eval_and_deploy_give_one_line_and_exit_2_for_a_damaged_run_config(
    tmp_path: Path, command: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from typer.testing import CliRunner

    from cadelac_cli.main import app

    monkeypatch.setenv("COLUMNS", "1000")
    monkeypatch.chdir(tmp_path)
    run = RunDir.create(tmp_path / "run", CONFIG, seed=0)
    run.save_checkpoint(_state(1), 1, best=True)
    args = {
        "eval": ["eval", "--controller", "cadelac", "--envs", "1", "--trajs", "1"],
        "deploy": ["deploy", "--robot", "sim", "--dry-run", "--controller", "cadelac"],
    }[command]
    for text in ("!!python/object/apply:os.system ['touch PWNED']\n", "- 1\n", "a: [1\n"):
        run.config_path.write_text(text)
        r = CliRunner().invoke(app, [*args, "--run", str(run.path), "--out", str(tmp_path / "o")])
        assert r.exit_code == 2, r.output
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and "config.yaml" in lines[0], r.output
    assert not (tmp_path / "PWNED").exists()
