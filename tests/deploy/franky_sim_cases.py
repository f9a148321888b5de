"""One deploy case against a running franky-sim, in its own process.

pylibfranka and franky cannot live in one process (both register the pybind11 type
``Duration``), so ``test_deploy_franky_sim.py`` runs each case here:
``python franky_sim_cases.py BACKEND HOST CASE OUT_DIR`` prints one JSON line.
"""

import json
import sys
from pathlib import Path

import numpy as np

from cadelac.deploy import DeployConfig, LoopConfig, SafetyConfig, deploy
from cadelac.deploy.feedforward import PolicySpec, make_feedforward
from cadelac.deploy.loop import run_loop
from cadelac.deploy.reference import DeployReference
from cadelac.deploy.robots import make_robot, parse_robot_url
from cadelac.robot import NominalModel, get_robot
from cadelac.trajectories.sampled import SplineReference

FAKE = "fakes:fake"
LOOP = LoopConfig(approach_min_time=1.0, settle_time=0.3)
# A trained CaDeLaC: settle long enough (25 MPC samples) for its context history (15) to
# fill before tracking starts, so the whole reference runs with the learned model (the
# nominal MPC drives the warm-up). The safety settings are the defaults, watchdog included.
TRAINED_LOOP = LoopConfig(approach_min_time=1.0, settle_time=0.5)


def _deploy(backend: str, host: str, out: Path, **kw: object) -> dict:
    base: dict[str, object] = dict(
        robot=f"{backend}://{host}",
        arm="fr3",
        controller="fake",
        factory=FAKE,
        reference="pick-place",
        duration=3.0,
        feedforward="process",
        loop=LOOP,
    )
    base.update(kw)
    s = deploy(DeployConfig(**base), out, force=True).summary  # type: ignore[arg-type]
    return {
        "completed": s["deploy"]["completed"],
        "stop_reason": s["deploy"]["stop_reason"],
        "robot": s["robot"],
        "mode": s["mode"],
        "position_rmse": s["episodes"][0]["position_rmse"] if s["episodes"] else None,
        "ee_rmse": s["episodes"][0]["ee_rmse"] if s["episodes"] else None,
        "timing": s["deploy"]["timing"],
        "trained_on": s["deploy"]["trained_on"],
        "solver_status": s["solver_status"],
        "files": sorted(p.name for p in out.iterdir()),
    }


def _joint_limit(backend: str, host: str) -> dict:
    spec = get_robot("fr3")
    # franky-sim's joint friction against Kp = 10 lags the arm; allow it (below franky's
    # 0.5 rad error clip) so that the position guard is what trips.
    safety = SafetyConfig(position_margin=0.1, max_tracking_error=0.45)
    # Joint 1 from home towards its upper limit at 0.3 rad/s (run_loop does not pre-check).
    t = np.linspace(0.0, 12.0, 121)
    q = np.tile(spec.q_home, (t.size, 1))
    q[:, 0] = np.minimum(0.3 * t, spec.q_max[0] + 0.2)
    ref = DeployReference("to-limit", SplineReference(t, q), 12.0)
    robot = make_robot(parse_robot_url(f"{backend}://{host}"), spec, safety)
    ff = make_feedforward("process", PolicySpec("fake", "fr3", factory=FAKE), 7)
    ff.start(spec.q_home)
    try:
        with robot:
            res = run_loop(
                robot, ff, ref, NominalModel(spec), LoopConfig(settle_time=0.3, safety=safety)
            )
            after = robot.read_state()
    finally:
        ff.close()
    return {
        "stop_reason": res.stop_reason,
        "q1_max": float(np.max(res.cycles["q"][:, 0])),
        "q1_limit": spec.q_max[0],
        "q_after": after.q.tolist(),
        "qd_after": after.qd.tolist(),
    }


def main() -> None:
    backend, host, case, out = sys.argv[1:5]
    if case == "track":
        r = _deploy(backend, host, Path(out))
    elif case == "trained":
        r = _deploy(
            backend,
            host,
            Path(out),
            controller="cadelac",
            factory=None,
            run_dir=sys.argv[5],
            loop=TRAINED_LOOP,
        )
    elif case == "stale":
        r = _deploy(backend, host, Path(out), feedforward="thread", options={"hang_after": 40})
    elif case == "wild":
        r = _deploy(backend, host, Path(out), options={"scale": 6.0})
    elif case == "limit":
        r = _joint_limit(backend, host)
    else:
        raise SystemExit(f"unknown case {case}")
    print("RESULT " + json.dumps(r))


if __name__ == "__main__":
    main()
