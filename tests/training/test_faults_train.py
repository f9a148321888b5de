"""``cadelac train`` under faults: a kill at any point loses at most the work since the last
checkpoint, and never a ``metrics.csv`` row; a run killed before its first checkpoint can be
resumed or started again in place; a refused resume writes nothing; messages name what
exists; a damaged run config is one clear line.

The kills are real (SIGKILL of a ``cadelac train`` subprocess) at points made deterministic
by waiting for a file, or by a patched writer that kills its own process. The dataset is
synthetic (the residual of a point-mass payload along sinusoids) and the model tiny.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml
from fault_support import finish, start_cli, start_python, wait_until
from typer.testing import CliRunner

from cadelac.dynamics import load_model
from cadelac.errors import ConfigError, RunDirError
from cadelac.io import REQUIRED_ARRAYS, DatasetAttrs, DatasetBuilder, EpisodeRecord
from cadelac.io.rundir import is_untrained
from cadelac.robot import NominalModel, Payload
from cadelac.training import TrainingDivergedError, train_from_cli
from cadelac.training import objective as objective_module
from cadelac_cli.main import app

TINY: dict[str, Any] = {
    "model": {"hidden": [8], "nz": 2, "lstm_hidden": 4, "lstm_layers": 1, "n_history": 5},
    "batch_size": 64,
    "epochs": 3,
    "lr": 3e-3,
    "threads": 1,
}
T = 40
# Columns that depend on the machine's speed, not on the training.
TIMING = {"samples_per_s", "seconds"}


def _episode(nominal: NominalModel, env: int, traj: int, payload: Payload) -> EpisodeRecord:
    rng = np.random.default_rng(100 * env + traj)
    t = 0.02 * np.arange(T)
    a, w, phi = rng.uniform(0.1, 0.4, 7), rng.uniform(1, 3, 7), rng.uniform(0, 6, 7)
    q = nominal.spec.q0 + a * np.sin(w * t[:, None] + phi)
    qd = a * w * np.cos(w * t[:, None] + phi)
    qdd = -a * w**2 * np.sin(w * t[:, None] + phi)
    tau_nom = nominal.rnea_batch(q, qd, qdd)
    tau = nominal.with_payload(payload).rnea_batch(q, qd, qdd)
    arrays = dict(q=q, qd=qd, qdd=qdd, qdd_true=qdd, tau=tau, tau_nom=tau_nom)
    arrays |= dict(tau_res=tau - tau_nom, q_ref=q, qd_ref=qd, qdd_ref=qdd)
    assert set(arrays) == set(REQUIRED_ARRAYS)
    return EpisodeRecord(
        env_id=env,
        traj_id=traj,
        payload_mass=payload.mass,
        payload_com=payload.com_array,
        seed=traj,
        q0=q[0],
        t=t,
        coeff_a=np.zeros((5, 7)),
        coeff_b=np.zeros((5, 7)),
        **arrays,
    )


def _write_dataset(path: Path, nominal: NominalModel, heavy: float = 2.0) -> Path:
    attrs = DatasetAttrs(
        robot="panda", dt=0.02, joint_names=nominal.spec.joint_names, config={}, seed=0
    )
    b = DatasetBuilder(path, attrs)
    payloads = {0: Payload(), 1: Payload(1.0, (0.0, 0.0, 0.05)), 2: Payload(heavy, (0.05, 0, 0.1))}
    payloads[3] = Payload(1.5, (0.0, 0.05, 0.08))
    for env, p in payloads.items():
        b.write_env(env, [_episode(nominal, env, k, p) for k in range(2)])
    return b.finalize([0, 1, 2], [3])


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory, panda_nominal: NominalModel) -> Path:
    """The dataset, the config file and an uninterrupted reference run."""
    d = tmp_path_factory.mktemp("train_faults")
    _write_dataset(d / "data.h5", panda_nominal)
    (d / "tiny.yaml").write_text(yaml.safe_dump(TINY))
    train_from_cli(d / "data.h5", d / "full", "smoke", config=TINY)
    return d


def _cli_args(work: Path, run: Path) -> list[str]:
    data, config = str(work / "data.h5"), str(work / "tiny.yaml")
    return ["train", "--data", data, "--run", str(run), "--preset", "smoke", "--config", config]


def _resume_args(work: Path, run: Path) -> list[str]:
    """The resume a user types: the stored config is the base (no preset, no config file)."""
    return ["train", "--data", str(work / "data.h5"), "--run", str(run), "--resume"]


def _state(run: Path, which: str = "last") -> dict[str, Any]:
    return torch.load(run / "checkpoints" / f"{which}.pt", weights_only=True)


def _same_tensors(a: Any, b: Any) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same_tensors(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same_tensors(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _assert_same_run(run: Path, ref: Path) -> None:
    """Bit-identical weights and optimizer state, and the same metrics rows (timing aside)."""
    for which in ("last", "best"):
        a, b = load_model(run, which).state_dict(), load_model(ref, which).state_dict()
        assert _same_tensors(a, b), which
    assert _same_tensors(_state(run)["optimizer"], _state(ref)["optimizer"])
    rows = [{k: v for k, v in r.items() if k not in TIMING} for r in _metrics(run)]
    assert rows == [{k: v for k, v in r.items() if k not in TIMING} for r in _metrics(ref)]


def _metrics(run: Path) -> list[dict[str, str]]:
    import csv

    with open(run / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------- kills


def test_killed_before_the_first_checkpoint_resumes_or_restarts_in_place(
    work: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    proc = start_cli([*_cli_args(work, run), "--no-progress"], tmp_path)
    wait_until(proc, lambda: (run / "meta.json").is_file())
    os.kill(proc.pid, signal.SIGKILL)
    finish(proc)
    assert not list((run / "checkpoints").glob("*.pt")), "the kill must precede the checkpoint"
    assert is_untrained(run)
    shutil.copytree(run, tmp_path / "again")

    # --resume: nothing was trained, so it starts over from the stored config.
    r = CliRunner().invoke(app, [*_resume_args(work, run), "--no-progress"])
    assert r.exit_code == 0, r.output
    _assert_same_run(run, work / "full")
    # A fresh run with the same --run reuses the directory.
    r = CliRunner().invoke(app, [*_cli_args(work, tmp_path / "again"), "--no-progress"])
    assert r.exit_code == 0, r.output
    _assert_same_run(tmp_path / "again", work / "full")


KILL_IN = """
import os, signal, sys
from cadelac.io.rundir import RunDir
calls = []
real = getattr(RunDir, {name!r})
def die(self, *args, **kwargs):
    calls.append(1)
    if len(calls) == {nth}:
        os.kill(os.getpid(), signal.SIGKILL)
    return real(self, *args, **kwargs)
setattr(RunDir, {name!r}, die)
from cadelac_cli.main import app
app({args!r})
"""


@pytest.mark.parametrize(
    ("name", "nth", "what"),
    [
        # After epoch 1's checkpoint file, before last.pt points at it (there is no last.pt).
        ("_point", 1, "no last"),
        # After last.pt moved to epoch 1, before best.pt does (there is no best.pt).
        ("_point", 2, "no best"),
        # After epoch 2's checkpoint, before its metrics row.
        ("append_metrics", 2, "no row"),
    ],
)
def test_a_kill_inside_the_epoch_end_writes_loses_nothing(
    work: Path, tmp_path: Path, name: str, nth: int, what: str
) -> None:
    run = tmp_path / "run"
    code = KILL_IN.format(name=name, nth=nth, args=[*_cli_args(work, run), "--no-progress"])
    rc, _, err = finish(start_python(code, tmp_path))
    assert rc == -signal.SIGKILL, err
    ckpt = run / "checkpoints"
    if what == "no last":
        assert (ckpt / "epoch_0001.pt").is_file() and not (ckpt / "last.pt").exists()
    elif what == "no best":
        assert (ckpt / "last.pt").exists() and not (ckpt / "best.pt").exists()
    else:
        assert (ckpt / "epoch_0002.pt").is_file() and len(_metrics(run)) == 1

    r = CliRunner().invoke(app, [*_resume_args(work, run), "--no-progress"])
    assert r.exit_code == 0, r.output
    assert [int(m["epoch"]) for m in _metrics(run)] == [1, 2, 3]
    _assert_same_run(run, work / "full")


# --------------------------------------------------------------------------- refusals, messages


def test_a_refused_resume_changes_nothing_on_disk(
    work: Path, tmp_path: Path, panda_nominal: NominalModel
) -> None:
    run = tmp_path / "run"
    shutil.copytree(work / "full", run)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(ConfigError, match="config differs"):
        train_from_cli(work / "data.h5", run, config={"lr": 1e-2}, resume=True)
    other = _write_dataset(tmp_path / "other.h5", panda_nominal, heavy=3.0)
    with pytest.raises(ConfigError, match="another dataset"):
        train_from_cli(other, run, resume=True)
    after = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert after == before


def test_divergence_before_any_checkpoint_says_so_and_the_run_can_start_again(
    work: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = objective_module.objective_terms
    monkeypatch.setattr(objective_module, "objective_terms", lambda *a: real(*a) * math.nan)
    run = tmp_path / "run"
    with pytest.raises(TrainingDivergedError) as info:
        train_from_cli(work / "data.h5", run, "smoke", config=TINY)
    message = str(info.value)
    assert "no checkpoint had been saved yet" in message and "last good" not in message
    with pytest.raises(RunDirError, match="holds no checkpoint: training stopped before"):
        load_model(run, "best")
    monkeypatch.setattr(objective_module, "objective_terms", real)
    train_from_cli(work / "data.h5", run, "smoke", config=TINY)  # same --run, fresh
    _assert_same_run(run, work / "full")


def test_a_mid_epoch_interrupt_leaves_the_best_checkpoint_alone(work: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(work / "full", run)
    best = (run / "checkpoints" / "best.pt").resolve().read_bytes()

    class InterruptAt:
        def on_start(self, epochs: int, start_epoch: int, batches_per_epoch: int) -> None:
            pass

        def on_batch(self, epoch: int, batch: int, loss: float, samples_per_s: float) -> None:
            if batch == 1:
                signal.raise_signal(signal.SIGINT)

        def on_epoch(self, stats: Any) -> None:
            pass

    with pytest.raises(KeyboardInterrupt):
        train_from_cli(work / "data.h5", run, epochs=5, resume=True, callbacks=InterruptAt())
    assert os.readlink(run / "checkpoints" / "last.pt") == "interrupted.pt"
    assert (run / "checkpoints" / "best.pt").resolve().read_bytes() == best
    meta = json.loads((run / "meta.json").read_text())
    assert len(meta["resumed"]) == 1


@pytest.mark.parametrize(
    "text",
    ["model: [1, 2\n", "!!python/object/apply:os.system ['echo owned']\n", "- 1\n- 2\n"],
)
def test_resume_with_a_damaged_config_is_one_line_and_exit_2(
    work: Path, tmp_path: Path, text: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "1000")
    run = tmp_path / "run"
    shutil.copytree(work / "full", run)
    (run / "config.yaml").write_text(text)
    r = CliRunner().invoke(app, _resume_args(work, run))
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "config.yaml" in lines[0] and "Traceback" not in r.output
