"""``cadelac collect`` through typer's CliRunner: user errors exit 2 with nothing written."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from cadelac.io import open_dataset
from cadelac_cli.main import app

runner = CliRunner()
TINY = ["--trajs", "1", "--duration", "0.2", "--workers", "1"]


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    # Rich wraps at the terminal width (80 under CliRunner); keep messages on one line.
    monkeypatch.setenv("COLUMNS", "1000")


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["collect", *args])


def write_yaml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def listing(d: Path) -> set[str]:
    return {p.name for p in d.iterdir()}


@pytest.mark.parametrize(
    ("yaml_text", "flags", "message"),
    [
        ("mass_range: [-1, 2]\n", [], "mass_range[0] must be >= 0"),
        ("mass_range: [3, 1]\n", [], "mass_range is inverted"),
        ("com_range: [0.3, -0.3]\n", [], "com_range is inverted"),
        ("envz: 3\n", [], "unknown key 'envz' in collect; valid: robot, envs"),
        ("sim:\n  dt: 0.1\n", [], "unknown key 'dt' in collect.sim"),
        ("envs: 1.5\n", [], "collect.envs must be an integer, got 1.5"),
        ("excitation: {max_tries: 0}\n", [], "collect.excitation.max_tries must be >= 1"),
        ('include_unloaded: "no"\n', [], "include_unloaded must be true or false, got 'no'"),
        ("sim: {q_noise_std: .nan}\n", [], "sim.q_noise_std must be a finite number, got NaN"),
        ("sim: 3\n", [], "collect.sim must be a mapping"),
        ("", ["--duration", "inf"], "duration must be a finite number, got inf"),
        ("", ["--duration", "nan"], "duration must be a finite number, got NaN"),
        ("", ["--envs", "1000000000000"], "envs must be >= 0 and <= 100000"),
        ("", ["--seed", "-1"], "seed must be >= 0, got -1"),
        ("", ["--envs", "5000", "--trajs", "10000"], "more than the 200,000,000"),
        ("", ["--duration", "0"], "duration must be > 0"),
        ("", ["--robot", "no-such-arm"], "unknown robot 'no-such-arm'"),
        ("", ["--trajs", "0"], "trajs must be >= 1"),
        ("- just\n- a list\n", [], "must hold a mapping"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_bad_input_exits_2_and_writes_nothing(
    tmp_path: Path, yaml_text: str, flags: list[str], message: str
) -> None:
    cfg = write_yaml(tmp_path / "cfg.yaml", yaml_text)
    out = tmp_path / "d.h5"
    result = invoke("--out", str(out), "--config", str(cfg), *flags)
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert listing(tmp_path) == {"cfg.yaml"}


def test_missing_config_file(tmp_path: Path) -> None:
    result = invoke("--out", str(tmp_path / "d.h5"), "--config", str(tmp_path / "nope.yaml"))
    assert result.exit_code == 2
    assert "does not exist" in result.output


@pytest.mark.parametrize(
    ("parent", "message"),
    [("missing", "output directory {p} does not exist"), ("a_file", "{p} is a file, not a dir")],
)
def test_bad_output_directory(tmp_path: Path, parent: str, message: str) -> None:
    (tmp_path / "a_file").write_text("")
    result = invoke("--out", str(tmp_path / parent / "d.h5"), "--envs", "1", *TINY)
    assert result.exit_code == 2, result.output
    assert message.format(p=tmp_path / parent) in result.output
    assert listing(tmp_path) == {"a_file"}


@pytest.mark.parametrize("out", ["", ".", "{tmp}"])
def test_output_must_be_a_file(tmp_path: Path, out: str) -> None:
    result = invoke("--out", out.format(tmp=tmp_path), "--envs", "1", *TINY)
    assert result.exit_code == 2, result.output
    assert "--out" in result.output
    assert "Traceback" not in result.output
    assert listing(tmp_path) == set()


def test_output_in_proc_is_refused_before_work(tmp_path: Path) -> None:
    # /proc takes no new files, not even from root: a real unwritable place on any Linux.
    result = invoke("--out", "/proc/cadelac-test/d.h5", "--envs", "1", *TINY)
    assert result.exit_code == 2, result.output
    assert "cannot create it in /proc" in result.output
    assert "Traceback" not in result.output


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into a read-only directory")
def test_unwritable_output_directory(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    try:
        result = invoke("--out", str(ro / "d.h5"), "--envs", "1", *TINY)
        assert result.exit_code == 2
        assert "not writable" in result.output
        assert listing(ro) == set()
    finally:
        ro.chmod(0o700)


def test_successful_run_prints_summary_then_refuses_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "d.h5"
    result = invoke("--out", str(out), "--envs", "1", "--seed", "1", *TINY)
    assert result.exit_code == 0, result.output
    for row in ("environments collected", "episodes", "samples (this run)", "throughput"):
        assert row in result.output
    assert "2 environments × 1 trajectories" in result.output
    with open_dataset(out) as ds:
        assert list(ds.env_ids) == [0, 1] and ds.num_samples == 20
    mtime = out.stat().st_mtime_ns

    again = invoke("--out", str(out), "--envs", "1", *TINY)
    assert again.exit_code == 2
    assert "already exists" in again.output and "--force" in again.output
    assert out.stat().st_mtime_ns == mtime
    assert listing(tmp_path) == {"d.h5"}

    forced = invoke("--out", str(out), "--envs", "1", "--no-unloaded", "--force", *TINY)
    assert forced.exit_code == 0, forced.output
    with open_dataset(out) as ds:
        assert list(ds.env_ids) == [1]


def test_flags_override_config_file(tmp_path: Path) -> None:
    cfg = write_yaml(
        tmp_path / "cfg.yaml",
        "envs: 5\ntrajs: 1\nduration: 0.2\nseed: 7\nmass_range: [1.0, 1.5]\n",
    )
    out = tmp_path / "d.h5"
    result = invoke("--out", str(out), "--config", str(cfg), "--envs", "1", "--workers", "1")
    assert result.exit_code == 0, result.output
    with h5py.File(out, "r") as f:
        stored = json.loads(f.attrs["config"])
    assert stored["envs"] == 1  # the flag wins
    assert stored["seed"] == 7 and stored["duration"] == 0.2  # the file's values stay
    assert stored["mass_range"] == [1.0, 1.5]
    with open_dataset(out) as ds:
        masses = [ep.payload_mass for ep in ds.episodes() if ep.env_id > 0]
    assert masses and all(1.0 <= m <= 1.5 for m in masses)
