"""Data validation on read and full-disk behaviour of the dataset writers.

* ``Dataset.check_values``: NaN/inf in any array and non-increasing ``t`` within an episode
  are refused with the array, the episode (name, env, traj) and the sample, whatever the
  block size of the pass; ``train`` refuses such a dataset with exit code 2 before it
  creates its run directory.
* A full disk: HDF5 segfaults when a write fails while it closes a file (h5py #914), so the
  writers put a file object between HDF5 and the disk. ``FullDisk`` makes that object's
  ``os.pwrite`` fail with ``ENOSPC`` (always runs); ``test_full_tmpfs_*`` fill a real 1 MiB
  tmpfs in a child process, so that a segfault fails the test instead of killing pytest
  (needs root to mount; skipped otherwise).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

import cadelac.io.hdf5 as hdf5_mod
import cadelac.io.validation as validation_mod
from cadelac.errors import DatasetError
from cadelac.io import (
    REQUIRED_ARRAYS,
    DatasetAttrs,
    DatasetBuilder,
    EpisodeRecord,
    dataset_fingerprint,
    open_dataset,
    validate_dataset,
    write_log,
)

JOINTS3 = ("j1", "j2", "j3")
PANDA = tuple(f"panda_joint{i}" for i in range(1, 8))
ENVS = {0: [6, 4], 1: [5], 2: [7, 3]}  # env -> episode lengths; rows 0-5, 6-9, 10-14, ...
runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "1000")  # error lines stay whole under CliRunner


def attrs(kind: str = "dataset", joints: tuple[str, ...] = JOINTS3) -> DatasetAttrs:
    return DatasetAttrs(
        robot="panda", dt=0.02, joint_names=joints, config={"a": 1}, seed=3, kind=kind
    )


def episode(env: int, traj: int, T: int, nq: int = 3, **kw: Any) -> EpisodeRecord:
    rng = np.random.default_rng(100 * env + traj)
    fields: dict[str, Any] = {name: rng.standard_normal((T, nq)) for name in REQUIRED_ARRAYS}
    fields |= {
        "env_id": env,
        "traj_id": traj,
        "payload_mass": 0.5 * env,
        "payload_com": np.zeros(3),
        "seed": traj,
        "q0": np.zeros(nq),
        "t": 0.02 * np.arange(T),  # every episode starts again at t = 0
        "coeff_a": rng.standard_normal((5, nq)),
        "coeff_b": rng.standard_normal((5, nq)),
    }
    return EpisodeRecord(**(fields | kw))


def build(path: Path, envs: dict[int, list[int]] = ENVS, nq: int = 3) -> Path:
    joints = JOINTS3 if nq == 3 else PANDA
    b = DatasetBuilder(path, attrs(joints=joints))
    for env, lengths in envs.items():
        b.write_env(env, [episode(env, k, T, nq) for k, T in enumerate(lengths)])
    return b.finalize([e for e in envs if e != max(envs)], [max(envs)])


def poke(path: Path, key: str, row: int, col: int | None, value: float) -> None:
    """Overwrite one element of ``/data/key`` in place, as a corrupted file would hold it."""
    with h5py.File(path, "r+") as f:
        if col is None:
            f["data"][key][row] = value
        else:
            f["data"][key][row, col] = value


# --------------------------------------------------------------------------- value checks

# Block sizes of the pass: one row per block (every episode start and every carried t sits
# on a block boundary), a few rows, and the default.
BLOCKS = [1, 40, validation_mod._CHECK_BLOCK_BYTES]

UP = "does not increase"
BAD_VALUES = [
    # array, row, column, value written there, what is wrong, where (episode, sample, ...)
    ("q", 12, 1, np.nan, "holds NaN", "e001_t000 (env 1, traj 0), sample 2, column 1"),
    ("tau_res", 24, 2, np.inf, "holds +inf", "e002_t001 (env 2, traj 1), sample 2, column 2"),
    ("qdd_ref", 0, 0, -np.inf, "holds -inf", "e000_t000 (env 0, traj 0), sample 0, column 0"),
    ("qdd_true", 9, 2, np.nan, "holds NaN", "e000_t001 (env 0, traj 1), sample 3, column 2"),
    ("t", 7, None, np.nan, "holds NaN", "e000_t001 (env 0, traj 1), sample 1"),
    ("t", 8, None, 0.02, UP, "e000_t001 (env 0, traj 1), sample 2: 0.02 s, then 0.02 s"),
    ("t", 20, None, 0.0, UP, "e002_t000 (env 2, traj 0), sample 5: 0.08 s, then 0.0 s"),
    ("t", 10, None, 5.0, UP, "e001_t000 (env 1, traj 0), sample 1: 5.0 s, then 0.02 s"),
]  # fmt: skip


@pytest.mark.parametrize("block", BLOCKS)
def test_clean_dataset_passes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, block: int) -> None:
    monkeypatch.setattr(validation_mod, "_CHECK_BLOCK_BYTES", block)
    path = build(tmp_path / "d.h5")
    with open_dataset(path) as ds:
        ds.check_values()  # t restarts at 0 in every episode: not a decrease
    assert validate_dataset(path, values=True).kind == "dataset"


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize(("key", "row", "col", "value", "what", "where"), BAD_VALUES)
def test_bad_values_are_refused_by_array_and_episode(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    block: int,
    key: str,
    row: int,
    col: int | None,
    value: float,
    what: str,
    where: str,
) -> None:
    # Imported here: the tmpfs tests' child process imports this module and needs no torch.
    from cadelac.training.data import load_training_data

    monkeypatch.setattr(validation_mod, "_CHECK_BLOCK_BYTES", block)
    path = build(tmp_path / "d.h5")
    poke(path, key, row, col, value)
    validate_dataset(path)  # structure is fine: only the values are wrong
    expected = (
        f"{path}: array '{key}' {what} in episode {where}; re-collect the data or drop that episode"
    )
    with pytest.raises(DatasetError) as exc:
        validate_dataset(path, values=True)
    assert str(exc.value) == expected
    with pytest.raises(DatasetError) as exc:
        load_training_data(path, nq=3, n_history=2)
    assert str(exc.value) == expected


@pytest.mark.parametrize(
    ("column", "index"), [("payload_mass", (2,)), ("q0", (1, 2)), ("coeff_b", (4, 0, 1))]
)
def test_non_finite_episode_columns_are_refused(
    tmp_path: Path, column: str, index: tuple[int, ...]
) -> None:
    path = build(tmp_path / "d.h5")
    with h5py.File(path, "r+") as f:
        values = f["episodes"][column][()]
        values[index] = np.inf
        f["episodes"][column][...] = values
    names = [
        f"e{e:03d}_t{k:03d} (env {e}, traj {k})" for e, n in ENVS.items() for k in range(len(n))
    ]
    with pytest.raises(DatasetError) as exc:
        validate_dataset(path, values=True)
    assert str(exc.value) == (
        f"{path}: episode column '{column}' is not finite for episode {names[index[0]]}; "
        "re-collect the data or drop that episode"
    )


def test_only_the_first_bad_sample_is_named_and_extras_are_checked(tmp_path: Path) -> None:
    path = tmp_path / "log.h5"
    eps = [
        episode(4, k, 5, coeff_a=None, coeff_b=None, extra_arrays={"ee_pos": np.zeros((5, 3))})
        for k in range(2)
    ]
    write_log(path, attrs("eval-log"), eps)
    poke(path, "ee_pos", 8, 1, np.nan)
    poke(path, "ee_pos", 9, 0, np.inf)
    with open_dataset(path) as ds:
        ds.check_values(["q", "t"])  # the fields asked for are clean
        with pytest.raises(
            DatasetError,
            match=r"'ee_pos' holds NaN in episode e004_t001 \(env 4, traj 1\), sample 3, column 1",
        ):
            ds.check_values()
        with pytest.raises(DatasetError, match="no array"):
            ds.check_values(["nope"])


def test_cli_train_refuses_a_dataset_with_nan(tmp_path: Path) -> None:
    from cadelac_cli.main import app

    path = build(tmp_path / "d.h5", {0: [30], 1: [30], 2: [30]}, nq=7)
    poke(path, "tau_res", 40, 3, np.nan)
    run = tmp_path / "run"
    r = runner.invoke(
        app, ["train", "--data", str(path), "--run", str(run), "--epochs", "1", "--no-progress"]
    )
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    (line,) = [x for x in r.output.splitlines() if x.strip()]
    assert line == (
        f"error: {path}: array 'tau_res' holds NaN in episode e001_t000 (env 1, traj 0), "
        "sample 10, column 3; re-collect the data or drop that episode"
    )
    assert not run.exists()  # refused before the run directory is made


# --------------------------------------------------------------------------- full disk


class FullDisk:
    """A disk that is full for every file the dataset writers open whose name matches.

    Replaces the writers' sink class, so that files matching ``pattern`` get ``after``
    bytes and then ``ENOSPC`` from ``os.pwrite`` (a short write first, as a real disk
    gives); files of other names, and every HDF5 read, use the real disk.
    """

    def __init__(self, monkeypatch: pytest.MonkeyPatch, pattern: str, after: int = 0) -> None:
        self.pattern, self.after = re.compile(pattern), after
        self.hits: list[str] = []
        left: dict[int, int] = {}  # fd -> bytes the disk still takes
        real_sink, real_pwrite = hdf5_mod.NoFailFile, os.pwrite
        outer = self

        class Sink(real_sink):  # type: ignore[misc, valid-type]
            def __init__(self, path: Path) -> None:
                super().__init__(path)
                left.pop(self._fd, None)  # fds are reused
                if outer.pattern.search(path.name):
                    outer.hits.append(path.name)
                    left[self._fd] = outer.after

        def pwrite(fd: int, data: Any, offset: int) -> int:
            if fd not in left:
                return real_pwrite(fd, data, offset)
            n = memoryview(data).nbytes
            if n <= left[fd]:
                left[fd] -= n
                return real_pwrite(fd, data, offset)
            if left[fd] > 0:
                k, left[fd] = left[fd], 0
                return real_pwrite(fd, memoryview(data).cast("B")[:k], offset)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(hdf5_mod, "NoFailFile", Sink)
        monkeypatch.setattr(os, "pwrite", pwrite)


def tmp_files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if ".tmp" in p.name]


def log_episodes(T: int = 50) -> list[EpisodeRecord]:
    return [episode(1, k, T, coeff_a=None, coeff_b=None) for k in range(3)]


@pytest.mark.parametrize("fraction", [0.0, 0.02, 0.3, 0.7, 0.98])
def test_full_disk_while_writing_a_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fraction: float
) -> None:
    ref = write_log(tmp_path / "ref.h5", attrs("eval-log"), log_episodes())
    size = ref.stat().st_size
    path = tmp_path / "out" / "episodes.h5"
    disk = FullDisk(monkeypatch, r"^episodes\.h5\.tmp-", after=int(fraction * size))
    with pytest.raises(DatasetError) as exc:
        write_log(path, attrs("eval-log"), log_episodes())
    assert disk.hits == [f"episodes.h5.tmp-{os.getpid()}"]
    assert str(exc.value) == (
        f"{path}: cannot write: No space left on device (errno 28); free some space and run "
        "it again"
    )
    assert not path.exists() and not tmp_files(tmp_path)
    monkeypatch.undo()  # space freed: the same call now succeeds
    write_log(path, attrs("eval-log"), log_episodes())
    assert dataset_fingerprint(path) == dataset_fingerprint(ref)


@pytest.mark.parametrize(
    ("pattern", "names"),
    [
        (r"^env_0001\.h5\.tmp-", "env_0001.h5"),  # a shard
        (r"^d\.h5\.tmp-", "d.h5"),  # the merge at finalize
    ],
)
def test_full_disk_while_collecting_then_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, pattern: str, names: str
) -> None:
    ref = build(tmp_path / "ref" / "d.h5")
    final = tmp_path / "d.h5"
    FullDisk(monkeypatch, pattern, after=3000)
    b = DatasetBuilder(final, attrs())
    with pytest.raises(DatasetError, match="--resume") as exc:
        for env, lengths in ENVS.items():
            b.write_env(env, [episode(env, k, T) for k, T in enumerate(lengths)])
        b.finalize([0, 1], [2])
    where = final if names == "d.h5" else b.partial_dir / names
    assert str(exc.value).startswith(f"{where}: cannot write: No space left on device")
    assert not final.exists() and not tmp_files(tmp_path)
    kept = b.completed_envs()
    assert kept == ({0} if names != "d.h5" else {0, 1, 2})

    monkeypatch.undo()
    resumed = DatasetBuilder(final, attrs(), resume=True)
    for env in sorted(set(ENVS) - kept):
        resumed.write_env(env, [episode(env, k, T) for k, T in enumerate(ENVS[env])])
    resumed.finalize([0, 1], [2])
    assert dataset_fingerprint(final) == dataset_fingerprint(ref)
    assert not tmp_files(tmp_path)


def test_finalize_refuses_up_front_when_the_merge_cannot_fit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    b = DatasetBuilder(tmp_path / "d.h5", attrs())
    b.write_env(0, [episode(0, 0, 5)])
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=1000))
    with pytest.raises(
        DatasetError,
        match=r"d\.h5: cannot write: No space left on device \(the merged file needs about "
        r"\d+ kB, 1 kB are free\) \(errno 28\); free some space and rerun with --resume",
    ):
        b.finalize([0], [])
    assert b.completed_envs() == {0} and not tmp_files(tmp_path)


def test_stale_temporaries_of_dead_writers_are_swept_on_resume(tmp_path: Path) -> None:
    final = tmp_path / "d.h5"
    b = DatasetBuilder(final, attrs())
    b.write_env(0, [episode(0, 0, 5)])
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    pid = int(dead.stdout)  # a process that has exited
    stale = [b.partial_dir / f"env_0001.h5.tmp-{pid}", tmp_path / f"d.h5.tmp-{pid}"]
    alive = b.partial_dir / f"env_0002.h5.tmp-{os.getppid()}"  # a live writer's file stays
    for p in (*stale, alive):
        p.write_bytes(b"half a file")
    DatasetBuilder(final, attrs(), resume=True)
    assert not any(p.exists() for p in stale) and alive.exists()


def test_cli_collect_full_disk_then_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cadelac_cli.main import app

    args = ["--envs", "2", "--trajs", "1", "--duration", "0.2", "--workers", "1", "--seed", "5"]
    ref = tmp_path / "ref.h5"
    assert runner.invoke(app, ["collect", "--out", str(ref), *args]).exit_code == 0
    out = tmp_path / "d.h5"
    FullDisk(monkeypatch, r"^env_0001\.h5\.tmp-")
    r = runner.invoke(app, ["collect", "--out", str(out), *args])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    (line,) = [x for x in r.output.splitlines() if "error:" in x]
    assert line == (
        f"error: {out}.partial/env_0001.h5: cannot write: No space left on device (errno 28); "
        "free some space and rerun with --resume (finished environments are kept)"
    )
    assert not tmp_files(tmp_path)
    monkeypatch.undo()
    r = runner.invoke(app, ["collect", "--out", str(out), *args, "--resume"])
    assert r.exit_code == 0, r.output
    assert dataset_fingerprint(out) == dataset_fingerprint(ref)


def test_cli_eval_full_disk_gives_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cadelac_cli.main import app

    out = tmp_path / "ev"
    args = ["eval", "--controller", "lqr", "--envs", "1", "--trajs", "1", "--duration", "0.2"]
    FullDisk(monkeypatch, r"\.h5\.tmp-")  # every episode log hits the full disk
    r = runner.invoke(app, [*args, "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    (line,) = [x for x in r.output.splitlines() if "error:" in x]
    assert re.fullmatch(
        rf"error: {re.escape(str(out))}/\S+\.h5: cannot write: No space left on device "
        r"\(errno 28\); free some space and run it again",
        line,
    ), line
    assert not tmp_files(tmp_path)
    monkeypatch.undo()
    r = runner.invoke(app, [*args, "--out", str(out), "--force"])
    assert r.exit_code == 0, r.output
    assert validate_dataset(out / "episodes.h5").kind == "eval-log"


# --------------------------------------------------------------------------- a real full disk

CHILD = textwrap.dedent(
    """
    import json, os, sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[2])
    import test_dataset_validation as h
    from cadelac.errors import DatasetError
    from cadelac.io import DatasetBuilder, write_log, validate_dataset

    root, step = Path(sys.argv[1]), sys.argv[3]
    out = {}
    if step == "logs":
        # Leave less and less room: every outcome is a whole file or one clean error.
        for free_kib in (600, 300, 120, 40, 8, 0):
            filler = root / "filler"
            filler.unlink(missing_ok=True)
            total = os.statvfs(root).f_bavail * os.statvfs(root).f_frsize
            with open(filler, "wb") as fh:
                try:
                    fh.write(bytes(max(0, total - 1024 * free_kib)))
                except OSError:
                    pass
            path = root / f"log_{free_kib}.h5"
            try:
                write_log(path, h.attrs("eval-log"), h.log_episodes(1000))
                validate_dataset(path)
                out[free_kib] = "ok"
            except DatasetError as e:
                out[free_kib] = str(e)
            path.unlink(missing_ok=True)
        (root / "filler").unlink()
    else:
        b = DatasetBuilder(root / "d.h5", h.attrs(), resume=step == "resume")
        try:
            for env in range(8):
                if env not in b.completed_envs():
                    b.write_env(env, [h.episode(env, k, 2000) for k in range(2)])
            b.finalize(range(7), [7])
            out["result"] = "finalized"
        except DatasetError as e:
            out["result"] = str(e)
        out["kept"] = sorted(b.completed_envs())
    out["files"] = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    print(json.dumps(out))
    """
)


@pytest.fixture
def tmpfs(tmp_path: Path) -> Any:
    """A 1 MiB tmpfs, or a skip when this process cannot mount one (needs root)."""
    if sys.platform != "linux" or os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root on Linux")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def child(root: Path, step: str) -> dict[str, Any]:
    res = subprocess.run(
        [sys.executable, "-c", CHILD, str(root), str(Path(__file__).parent), step],
        capture_output=True,
        text=True,
        timeout=120,
    )
    # A segfault shows here as returncode -11 instead of killing the test run.
    assert res.returncode == 0, (res.returncode, res.stderr[-2000:])
    return json.loads(res.stdout.splitlines()[-1])  # type: ignore[no-any-return]


def test_full_tmpfs_logs_fail_cleanly(tmpfs: Path) -> None:
    out = child(tmpfs, "logs")
    assert out["600"] == "ok"  # a log of 3 x 1000 samples is ~0.4 MB
    for free in ("300", "120", "40", "8", "0"):
        assert re.fullmatch(
            rf"{tmpfs}/log_{free}\.h5: cannot write: No space left on device \(errno 28\); "
            "free some space and run it again",
            out[free],
        ), out[free]
    assert out["files"] == []  # no temporary file, no filler


def test_full_tmpfs_collection_resumes(tmpfs: Path, tmp_path: Path) -> None:
    first = child(tmpfs, "first")
    # 8 shards of ~0.5 MB cannot fit in 1 MiB: the first is kept, then a clean error.
    assert re.fullmatch(
        rf"{tmpfs}/d\.h5\.partial/env_\d{{4}}\.h5: cannot write: No space left on device "
        r"\(errno 28\); free some space and rerun with --resume \(finished environments are "
        r"kept\)",
        first["result"],
    ), first["result"]
    shards = [f for f in first["files"] if f.startswith("d.h5.partial/env_")]
    assert shards == [f"d.h5.partial/env_{e:04d}.h5" for e in first["kept"]]
    assert 0 < len(first["kept"]) < 8
    subprocess.run(["mount", "-o", "remount,size=16m", str(tmpfs)], check=True)
    second = child(tmpfs, "resume")
    assert second["result"] == "finalized" and second["files"] == ["d.h5"]
    ref = tmp_path / "ref"
    ref.mkdir()
    child(ref, "first")
    assert dataset_fingerprint(tmpfs / "d.h5") == dataset_fingerprint(ref / "d.h5")
