"""``cadelac collect`` under faults: killed, interrupted or terminated, it keeps its finished
environments, leaves no worker behind, and ``--resume`` gives the uninterrupted data.

Each test starts the CLI in a subprocess at a tiny size and signals it at a point made
deterministic by waiting for its first finished shard on disk.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
from fault_support import (
    assert_all_end,
    finish,
    live_children,
    start_cli,
    wait_until,
)

from cadelac.collect import CollectConfig, collect
from cadelac.io import dataset_fingerprint, open_dataset

# 6 environments of 2 one-second trajectories on 2 workers: the first shard lands well
# before the last environment is done. The signal tests, which compare with nothing, collect
# more (LONG_ARGS) so that a loaded machine delaying the test's poll cannot let the collection
# finish before the signal arrives.
ARGS = ["--envs", "5", "--trajs", "2", "--duration", "1", "--seed", "3", "--workers", "2"]
LONG_ARGS = ["--envs", "40", "--trajs", "2", "--duration", "1", "--seed", "3", "--workers", "2"]
CONFIG = CollectConfig(envs=5, trajs=2, duration=1.0, seed=3)
ARRAYS = ("t", "q", "qd", "qdd", "qdd_true", "tau", "tau_nom", "tau_res", "q_ref", "qd_ref")


def shards(out: Path) -> list[Path]:
    return sorted(out.with_name(out.name + ".partial").glob("env_*.h5"))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("full") / "full.h5"
    collect(CONFIG, out, workers=1)
    return out


def test_kill_9_mid_collection_then_resume_gives_the_same_data_and_no_orphans(
    tmp_path: Path, uninterrupted: Path
) -> None:
    out = tmp_path / "cut.h5"
    proc = start_cli(["collect", *ARGS, "--out", str(out)], tmp_path)
    wait_until(proc, lambda: bool(shards(out)))
    workers = live_children(proc.pid)  # the pool's workers (and its resource tracker)
    assert len(workers) >= 2
    os.kill(proc.pid, signal.SIGKILL)
    finish(proc)
    assert_all_end(workers)
    kept = shards(out)
    assert 1 <= len(kept) < len(CONFIG.env_ids), "the kill must land mid-collection"

    summary = collect(CONFIG, out, workers=2, resume=True)
    assert summary.skipped_envs >= len(kept)
    with open_dataset(out) as a, open_dataset(uninterrupted) as b:
        assert a.episode_names == b.episode_names
        for name in a.episode_names:
            ea, eb = a.episode(name, dtype=np.float64), b.episode(name, dtype=np.float64)
            for k in ARRAYS:
                np.testing.assert_array_equal(ea.array(k), eb.array(k), err_msg=f"{name}/{k}")
    assert dataset_fingerprint(out) == dataset_fingerprint(uninterrupted)


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_ctrl_c_or_sigterm_stops_cleanly_keeps_shards_and_workers(tmp_path: Path, how: str) -> None:
    """Ctrl-C signals the whole process group (workers included); SIGTERM only the parent.
    Either way: exit 130, no traceback, the finished shards kept, no worker left."""
    out = tmp_path / "cut.h5"
    proc = start_cli(["collect", *LONG_ARGS, "--out", str(out)], tmp_path)
    wait_until(proc, lambda: bool(shards(out)))
    workers = live_children(proc.pid)  # the pool's workers (and its resource tracker)
    assert len(workers) >= 2
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        os.kill(proc.pid, signal.SIGTERM)
    rc, stdout, stderr = finish(proc)
    assert rc == 130, stderr
    assert "Traceback" not in stderr + stdout
    assert "rerun with --resume" in stdout
    assert_all_end(workers)
    assert shards(out) and not out.exists()
