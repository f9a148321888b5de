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
from cadelac.deploy.loop import APPROACH_KD, APPROACH_KP, TRACK, run_loop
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


# The loaded deploy holds a 3 kg pick with the fake (nominal inverse dynamics, which does
# not know the payload) behind stiff gains: at the paper's Kp (<= 10 N·m/rad) the ~20 N·m
# of unknown load on joint 2 would sag the arm past the tracking guard.
STIFF_LOOP = LoopConfig(kp=APPROACH_KP, kd=APPROACH_KD, approach_min_time=1.0, settle_time=0.3)
WINDOWS = {"before": (4.2, 4.95), "after": (5.5, 6.0)}  # [s] of tracking, both at rest at P1


def _loaded(backend: str, host: str, out: Path, control: str, nominal: bool = False) -> dict:
    """Pick-place's first 6 s on the sim server: the 3 kg pick at 5.0 s goes through the
    control channel; the mean state and total torque before and after it, at rest at P1."""
    cfg = DeployConfig(
        robot=f"{backend}://{host}",
        arm="fr3",
        controller="nominal" if nominal else "fake",
        factory=None if nominal else FAKE,
        reference="pick-place",
        duration=7.0 if nominal else 6.0,
        feedforward="process",
        loop=LOOP if nominal else STIFF_LOOP,
        sim_control=control,
    )
    o = deploy(cfg, out, force=True)
    s, c = o.summary, o.result.cycles  # type: ignore[union-attr]
    track = c["phase"] == TRACK
    tau = c["tau_cmd"] + c["g_nom"]  # the applied torque in the model's convention
    win = {}
    for name, (a, b) in WINDOWS.items():
        m = track & (c["t"] >= a) & (c["t"] <= b)
        win[name] = {"q": c["q"][m].mean(axis=0).tolist(), "tau": tau[m].mean(axis=0).tolist()}
    # When the world changed, seen in the physics: the first cycle after 4.9 s whose joint-2
    # torque has moved a quarter of the way from the before- to the after-level.
    b2, a2 = win["before"]["tau"][1], win["after"]["tau"][1]
    moved = track & (c["t"] >= 4.9) & (np.abs(tau[:, 1] - b2) > 0.25 * abs(a2 - b2))
    onset = float(c["t"][np.flatnonzero(moved)[0]]) if moved.any() else None
    import h5py

    with h5py.File(out / "episodes.h5", "r") as f:
        t_log, mass_log = f["data/t"][()], f["data/payload_mass_t"][()]
    return {
        "completed": s["deploy"]["completed"],
        "stop_reason": s["deploy"]["stop_reason"],
        "sim_server": s["deploy"].get("sim_server"),
        "windows": win,
        "onset_t": onset,
        "t": t_log.tolist(),
        "payload_mass_t": mass_log.tolist(),
        "position_rmse": s["episodes"][0]["position_rmse"],
        "timing": s["deploy"]["timing"],
    }


def _hold(host: str, control: str, mass: float, com: list[float]) -> dict:
    """Raw pylibfranka: hold the arm where it is with stiff PD torques; 1.5 s in, hang
    ``mass`` at ``com`` on the hand through the control channel; return the mean measured
    ``tau_J`` and ``q`` over the last 0.5 s before and after (robot clock)."""
    import threading

    import pylibfranka

    from cadelac.deploy.sim_channel import SimControl, parse_control_address
    from cadelac.robot.payload import Payload

    kp, kd = np.asarray(APPROACH_KP), np.asarray(APPROACH_KD)
    sim = SimControl(*parse_control_address(control))
    sim.set_payload(Payload(0.0, (0.0, 0.0, 0.0)))
    robot = pylibfranka.Robot(host, pylibfranka.RealtimeConfig.kIgnore)
    ctrl = robot.start_torque_control()
    s, _ = ctrl.readOnce()
    q0, t0 = np.asarray(s.q), s.time.to_sec()
    rows: list[tuple[float, np.ndarray, np.ndarray]] = []
    changer: threading.Thread | None = None
    while True:
        t = s.time.to_sec() - t0
        q, dq = np.asarray(s.q), np.asarray(s.dq)
        rows.append((t, q, np.asarray(s.tau_J)))
        if t >= 1.5 and changer is None:
            # In a thread: the request waits for the simulator's step, the loop must not.
            changer = threading.Thread(
                target=sim.set_payload, args=(Payload(mass, tuple(com)),), daemon=True
            )
            changer.start()
        if t >= 3.5:
            break
        ctrl.writeOnce(pylibfranka.Torques((kp * (q0 - q) - kd * dq).tolist()))
        s, _ = ctrl.readOnce()
    done = pylibfranka.Torques([0.0] * 7)
    done.motion_finished = True
    ctrl.writeOnce(done)
    assert changer is not None
    changer.join(5.0)
    state = sim.get()
    sim.set_payload(Payload(0.0, (0.0, 0.0, 0.0)))
    sim.close()
    ts = np.array([r[0] for r in rows])
    out = {}
    for name, (a, b) in (("before", (1.0, 1.5)), ("after", (3.0, 3.5))):
        m = (ts >= a) & (ts < b)
        out[name] = {
            "q": np.mean([r[1] for r, k in zip(rows, m, strict=True) if k], axis=0).tolist(),
            "tau_J": np.mean([r[2] for r, k in zip(rows, m, strict=True) if k], axis=0).tolist(),
        }
    out["server_mass"] = state["mass"]
    return out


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
    elif case == "loaded":
        r = _loaded(backend, host, Path(out), sys.argv[5])
    elif case == "loaded-nominal":
        r = _loaded(backend, host, Path(out), sys.argv[5], nominal=True)
    elif case == "hold":
        r = _hold(host, sys.argv[5], float(sys.argv[6]), [float(v) for v in sys.argv[7:10]])
    else:
        raise SystemExit(f"unknown case {case}")
    print("RESULT " + json.dumps(r))


if __name__ == "__main__":
    main()
