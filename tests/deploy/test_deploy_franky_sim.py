"""End to end against franky-sim (MuJoCo FR3 speaking the libfranka protocol on loopback),
through pylibfranka and through franky. Marked ``hardware``: run with ``pytest -m hardware``;
skipped with a reason where franky-sim / pylibfranka / franky are not installed.

The test starts ``franky-sim --simulator mujoco`` itself and runs every case in a fresh
process (``franky_sim_cases.py``): pylibfranka and franky cannot be imported together.

franky-sim compensates gravity (its own FR3 model plus a 0.73 kg hand) but not its joint
friction (MuJoCo ``frictionloss`` 0.25-1.14 N·m) nor the motor armature (0.07-0.2 kg·m²);
against the paper's small gains (Kp = 2-10 N·m/rad) the friction alone accounts for
~0.1 rad of position error with a nominal feed-forward, hence the bound below.
"""

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.hardware
BACKENDS = ("pylibfranka", "franky")
RMSE_BOUND = 0.15  # [rad], per joint, see the module docstring
CASES = Path(__file__).with_name("franky_sim_cases.py")


def _missing() -> str | None:
    for mod, pkg in (("franky_sim", "franky-sim"), ("pylibfranka", "pylibfranka")):
        if importlib.util.find_spec(mod) is None:
            return f"{pkg} is not installed (pip install '.[robot]')"
    if importlib.util.find_spec("franky") is None:
        return "franky-control is not installed (pip install '.[robot]')"
    return None


def _franky_sim_exe() -> str | None:
    local = Path(sys.executable).parent / "franky-sim"
    return str(local) if local.is_file() else shutil.which("franky-sim")


@pytest.fixture(scope="module")
def host() -> Iterator[str]:
    why = _missing()
    if why:
        pytest.skip(why)
    exe = _franky_sim_exe()
    if exe is None:
        pytest.skip("the franky-sim executable is not on PATH")
    proc = subprocess.Popen(
        [exe, "--simulator", "mujoco"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    found = None
    deadline = time.monotonic() + 60
    assert proc.stdout is not None
    while time.monotonic() < deadline and found is None:
        line = proc.stdout.readline()
        if not line:
            break
        if "using '" in line:
            found = line.split("using '")[1].split("'")[0]
    try:
        if found is None:
            pytest.fail("franky-sim did not report its address")
        yield found
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


def _case(backend: str, host: str, case: str, out: Path, *extra: str) -> dict[str, Any]:
    cmd = [sys.executable, str(CASES), backend, host, case, str(out), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-3000:] + p.stderr[-3000:]
    return json.loads(lines[-1].removeprefix("RESULT "))


@pytest.mark.parametrize("backend", BACKENDS)
def test_tracks_the_reference(host: str, backend: str, tmp_path: Path) -> None:
    r = _case(backend, host, "track", tmp_path)
    t = r["timing"]
    assert r["completed"], r["stop_reason"]
    assert r["robot"] == "fr3" and r["mode"] == f"deploy-{backend}"
    assert np.all(np.asarray(r["position_rmse"]) < RMSE_BOUND), r["position_rmse"]
    assert t["clamped_cycles"] == 0
    assert t["mpc"]["answered"] >= 0.9 * t["mpc"]["samples"]
    assert t["missed_cycles"] < 0.05 * t["cycles"]
    assert {"episodes.h5", "loop.h5", "eval_results.json", "deploy_summary.json"} <= set(r["files"])


@pytest.mark.parametrize("backend", BACKENDS)
def test_trained_run(host: str, backend: str, tmp_path: Path) -> None:
    run = os.environ.get("CADELAC_DEPLOY_RUN")
    if not run:
        pytest.skip("set CADELAC_DEPLOY_RUN to an FR3-trained run directory")
    r = _case(backend, host, "trained", tmp_path, run)
    assert r["completed"], r["stop_reason"]
    assert np.all(np.asarray(r["position_rmse"]) < RMSE_BOUND)


@pytest.mark.parametrize("backend", BACKENDS)
def test_stale_mpc_stops(host: str, backend: str, tmp_path: Path) -> None:
    r = _case(backend, host, "stale", tmp_path)
    assert r["stop_reason"].startswith("watchdog"), r["stop_reason"]
    assert r["timing"]["faded_cycles"] > 50


@pytest.mark.parametrize("backend", BACKENDS)
def test_torque_over_the_limit(host: str, backend: str, tmp_path: Path) -> None:
    r = _case(backend, host, "wild", tmp_path)
    assert not r["completed"]
    assert r["stop_reason"].split(":")[0] in ("velocity-guard", "tracking-guard", "position-guard")
    assert r["timing"]["clamped_cycles"] + r["timing"]["rate_limited_cycles"] > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_joint_limit_guard(host: str, backend: str, tmp_path: Path) -> None:
    r = _case(backend, host, "limit", tmp_path)
    assert r["stop_reason"].startswith("position-guard: joint 1"), r["stop_reason"]
    assert r["q1_max"] < r["q1_limit"] - 0.05
    assert r["q_after"][0] < r["q1_limit"] and np.all(np.abs(r["qd_after"]) < 0.1)
