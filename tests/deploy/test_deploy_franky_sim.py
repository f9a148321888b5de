"""End to end against franky-sim (MuJoCo FR3 speaking the libfranka protocol on loopback),
through pylibfranka and through franky. Marked ``hardware``: run with ``pytest -m hardware``;
skipped with a reason where franky-sim / pylibfranka / franky are not installed.

The test starts ``franky-sim --simulator mujoco`` itself and runs every case in a fresh
process (``franky_sim_cases.py``): pylibfranka and franky cannot be imported together.

franky-sim compensates gravity (its own FR3 model plus a 0.73 kg hand) but not its joint
friction (MuJoCo ``frictionloss`` 0.25-1.14 N·m) nor the motor armature (0.07-0.2 kg·m²);
against the paper's small gains (Kp = 2-10 N·m/rad) the friction alone accounts for
~0.1 rad of position error with a nominal feed-forward, hence the bound below.

The trained-run case deploys ``--controller cadelac`` with a run the session builds itself
(:func:`fr3_run`): a tiny FR3 dataset from cadelac's own simulator (3 environments x 2
trajectories x 4 s), trained with the ``smoke`` preset (seconds), so the whole
collect -> train -> deploy chain runs for the FR3. ``CADELAC_DEPLOY_RUN=DIR`` deploys that
FR3-trained run instead. Measured on 2 shared cores, pick-place 3 s, per joint RMSE:
the inverse-dynamics fake 0.003-0.10 rad (the friction bound above), the nominal MPC
0.002-0.094 rad (joint 7 worst), the smoke-trained CaDeLaC 0.007-0.027 rad through either
backend (0.007-0.039 rad with the eps = 0.1 models before 74e52a9); its solves take 8-14 ms
median, 15-29 ms p99, so the default watchdog never fades. ``TRAINED_RMSE_BOUND`` is twice
the worst of those. A smoke model knows little (its validation RMSE is about the nominal
model's) and franky-sim's friction and armature are outside its training data: the MPC's
feedback over the horizon does most of the tracking; the bound checks that the learned
model does not spoil it, not that it learned franky-sim.

The first run compiles the CaDeLaC MPC (60-90 s, cached by architecture in
``$CADELAC_CACHE_DIR``); the fixture does it before any case starts.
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
TRAINED_RMSE_BOUND = 0.08  # [rad], per joint, the trained CaDeLaC, see the module docstring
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
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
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


# The FR3 joint-7 inertia is 0.002 kg·m², 5x below the data-collection LQR's default
# inertia floor (0.01, tuned on the Panda's 0.0067): with it the unloaded FR3 episodes
# diverge within 0.1 s and collect writes nothing. 0.003 keeps the Panda's ratio (1.5).
FR3_LQR_FLOOR = 0.003


@pytest.fixture(scope="session")
def fr3_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An FR3-trained run: ``$CADELAC_DEPLOY_RUN``, else collected and smoke-trained here."""
    override = os.environ.get("CADELAC_DEPLOY_RUN")
    if override:
        return Path(override)
    why = _missing()
    if why:
        pytest.skip(why)
    from cadelac.collect import CollectConfig, collect
    from cadelac.control.lqr import LQRConfig
    from cadelac.deploy.feedforward import PolicySpec, build_policy
    from cadelac.io.rundir import trained_robot
    from cadelac.training import train_from_cli

    root = tmp_path_factory.mktemp("fr3_run")
    cfg = CollectConfig(
        robot="fr3",
        envs=2,
        trajs=2,
        duration=4.0,
        val_fraction=0.34,  # one of the two payload environments validates
        lqr=LQRConfig(inertia_floor=FR3_LQR_FLOOR),
    )
    summary = collect(cfg, root / "fr3.h5", workers=2)
    assert summary.diverged == 0 and summary.episodes == 6 and summary.val_envs
    result = train_from_cli(root / "fr3.h5", root / "run", preset="smoke")
    assert result.joint_names == tuple(f"fr3_joint{i}" for i in range(1, 8))
    meta = json.loads((root / "run" / "meta.json").read_text())
    assert meta["extra"]["robot"] == "fr3" and trained_robot(root / "run") == "fr3"
    # Compile (or load) the CaDeLaC MPC here, not inside a case's time limit.
    build_policy(PolicySpec("cadelac", "fr3", run_dir=str(root / "run")))
    return root / "run"


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_trained_run(fr3_run: Path, host: str, backend: str, tmp_path: Path) -> None:
    r = _case(backend, host, "trained", tmp_path, str(fr3_run))
    t = r["timing"]
    print(  # shown with -rP: the numbers the bound is judged against
        f"{backend}: position RMSE {np.round(r['position_rmse'], 4).tolist()} rad, "
        f"solve {t['mpc']['solve_ms']['p50']:.1f}/{t['mpc']['solve_ms']['p99']:.1f} ms "
        f"(p50/p99), feed-forward age max {t['feedforward_age_ms']['max']:.0f} ms, "
        f"faded {t['faded_cycles']}, missed {t['missed_cycles']}/{t['cycles']}"
    )
    assert r["completed"] and r["stop_reason"] == "completed", r["stop_reason"]
    assert r["trained_on"] == "fr3" and r["mode"] == f"deploy-{backend}"
    assert np.all(np.asarray(r["position_rmse"]) < TRAINED_RMSE_BOUND), r["position_rmse"]
    assert t["clamped_cycles"] == 0
    assert t["mpc"]["answered"] >= 0.9 * t["mpc"]["samples"], t["mpc"]
    assert t["missed_cycles"] < 0.05 * t["cycles"]
    assert set(r["solver_status"]) == {"ok"}, r["solver_status"]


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
