"""``cadelac eval`` under faults: Ctrl-C prints one line and keeps the finished episodes, a
rerun with the same settings runs only the missing ones and writes what an uninterrupted
run writes; the parent killed with -9 takes its workers with it; a damaged run directory is
one clear line.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fault_support import assert_all_end, finish, live_children, start_cli, wait_until
from typer.testing import CliRunner

import cadelac.evaluate.runner as runner_module
from cadelac.errors import RunDirError
from cadelac.evaluate import EvalConfig, ScenarioConfig, evaluate
from cadelac.evaluate.runner import PARTIAL_DIR, EvalShared
from cadelac.io import open_dataset
from cadelac.results import RESULTS_FILE
from cadelac_cli.main import app

# 40 episodes on 2 workers: the first stored episode lands long before the last one is done,
# even when a loaded machine delays the test's poll and the signal (10 episodes raced to the
# end under a full parallel test run).
N_EPISODES = 40
SCENARIO = ScenarioConfig(envs=4, trajs=10, seed=3, duration=3.0)
ARGS = ["--controller", "lqr", "--envs", "4", "--trajs", "10", "--duration", "3", "--seed", "3"]
ARRAYS = ("t", "q", "qd", "qdd", "tau", "tau_res", "q_ref", "qd_ref", "tau_pred", "ee_pos")


def stored(out: Path) -> list[Path]:
    return sorted((out / PARTIAL_DIR).glob("ep_*.json"))


def config(**kw: Any) -> EvalConfig:
    return EvalConfig(controller="lqr", scenario_config=SCENARIO, **kw)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval") / "full"
    evaluate(config(), out)
    return out


def assert_same_evaluation(a: Path, b: Path) -> None:
    ra = json.loads((a / RESULTS_FILE).read_text())
    rb = json.loads((b / RESULTS_FILE).read_text())
    assert ra["episodes"] == rb["episodes"]  # metrics, bit for bit
    assert ra["aggregate"] == rb["aggregate"]
    assert (a / "metrics.csv").read_text() == (b / "metrics.csv").read_text()
    with open_dataset(a / "episodes.h5") as da, open_dataset(b / "episodes.h5") as db:
        assert da.episode_names == db.episode_names
        for name in da.episode_names:
            ea, eb = da.episode(name), db.episode(name)
            for k in ARRAYS:
                np.testing.assert_array_equal(ea.array(k), eb.array(k), err_msg=f"{name}/{k}")


def test_ctrl_c_prints_one_line_keeps_episodes_and_a_rerun_resumes_them(
    tmp_path: Path, uninterrupted: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "cut"
    proc = start_cli(["eval", *ARGS, "--workers", "2", "--out", str(out)], tmp_path)
    wait_until(proc, lambda: bool(stored(out)))
    workers = live_children(proc.pid)  # the pool's workers (and its resource tracker)
    assert len(workers) >= 2
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole group
    rc, stdout, stderr = finish(proc)
    assert rc == 130
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted"), stderr
    assert "Traceback" not in stdout + stderr
    assert_all_end(workers)
    kept = {int(p.stem.removeprefix("ep_")) for p in stored(out)}
    assert 1 <= len(kept) < N_EPISODES, "the interrupt must land mid-evaluation"
    assert not (out / RESULTS_FILE).exists()

    # The same settings again (one worker, so that the episodes run here can be seen).
    ran: list[int] = []
    real = runner_module._run_chunk

    def spy(shared: EvalShared, indices: list[int]) -> Any:
        ran.extend(indices)
        return real(shared, indices)

    monkeypatch.setattr(runner_module, "_run_chunk", spy)
    progress: list[tuple[int, int]] = []
    evaluate(config(), out, on_progress=lambda d, n: progress.append((d, n)))
    assert sorted(ran) == sorted(set(range(N_EPISODES)) - kept)
    assert progress[0] == (len(kept), N_EPISODES) and progress[-1] == (N_EPISODES, N_EPISODES)
    assert not (out / PARTIAL_DIR).exists()
    assert_same_evaluation(out, uninterrupted)


def test_kill_9_of_the_parent_leaves_no_worker(tmp_path: Path) -> None:
    out = tmp_path / "cut"
    proc = start_cli(["eval", *ARGS, "--workers", "2", "--out", str(out)], tmp_path)
    wait_until(proc, lambda: bool(stored(out)))
    workers = live_children(proc.pid)  # the pool's workers (and its resource tracker)
    assert len(workers) >= 2
    os.kill(proc.pid, signal.SIGKILL)
    finish(proc)
    assert_all_end(workers)
    assert stored(out)  # what was finished is on disk for the rerun


def test_stored_episodes_of_other_settings_are_refused_and_force_discards_them(
    tmp_path: Path,
) -> None:
    out = tmp_path / "ev"
    small = ScenarioConfig(envs=1, trajs=2, seed=3, duration=0.4)
    cfg = EvalConfig(controller="lqr", scenario_config=small)
    part = out / PARTIAL_DIR
    part.mkdir(parents=True)
    (part / "meta.json").write_text(json.dumps({"format": "cadelac-eval-partial", "seed": 9}))
    (part / "ep_00000.h5.tmp-123").write_text("torn")
    with pytest.raises(RunDirError, match=r"other settings.*--force"):
        evaluate(cfg, out)
    assert (part / "meta.json").is_file()  # refused: nothing touched
    evaluate(cfg, out, force=True)
    assert not part.exists() and (out / RESULTS_FILE).is_file()


def _run_dir(tmp_path: Path, config_text: str) -> Path:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text(config_text)
    (run / "meta.json").write_text(json.dumps({"seed": 0, "extra": {}}))
    return run


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("model: [1, 2\n", "is not a valid run config"),
        ("!!python/object/apply:os.system ['echo owned']\n", "python/object/apply"),
        ("- a\n- b\n", "must hold a mapping"),
    ],
)
def test_a_damaged_run_config_is_one_line_and_exit_2(
    tmp_path: Path, text: str, message: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "1000")
    run = _run_dir(tmp_path, text)
    out = tmp_path / "ev"
    r = CliRunner().invoke(
        app, ["eval", "--controller", "cadelac", "--run", str(run), *ARGS[2:], "--out", str(out)]
    )
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "config.yaml" in lines[0], r.output
    assert "Traceback" not in r.output
    # The library gives the same answer (what the CLI check above may have pre-empted).
    with pytest.raises(RunDirError, match=message):
        evaluate(EvalConfig(controller="cadelac", run_dir=str(run), scenario_config=SCENARIO), out)
    assert not out.exists() or not any(out.iterdir())
