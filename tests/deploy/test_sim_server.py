"""``cadelac sim-server``: franky-sim's FR3 with a physical payload, and deploys against it.

Default tests (``make test``, which installs the robot extra and sets
``CADELAC_REQUIRE_ROBOT=1`` so that a missing franky-sim fails instead of skipping): the
in-place model edit equals a fresh compile; the launcher starts and stops cleanly on SIGINT
and SIGTERM; the control channel changes the mass in place; bad input exits 2 with one line;
and one short loaded deploy through pylibfranka (the fake inverse-dynamics controller,
the pick-place's 3 kg pick sent at 5.0 s through the channel) shows the pick's gravity
torque. ``hardware`` tests: the static hold on raw pylibfranka (measured ``tau_J``) and a
loaded deploy of the nominal MPC.

The gravity expectation comes from the project's Pinocchio FR3 model: an extra mass ``m`` at
``c`` (hand frame) needs the joint torques ``J_c(q)ᵀ m g ẑ`` to hold it, ``J_c`` the
world-aligned point Jacobian at the mass, ``J_v - [R c]× J_ω``. Tolerance per joint,
``2 f_i + 0.05 |Δτ_i| + 0.1 N·m``, because: (1) at rest MuJoCo's joint friction loss
``f_i`` (franky-sim's fr3.xml: 1.137 N·m on joints 1-4, 0.763 / 0.44 / 0.248 on 5-7) holds
any torque within ``[-f_i, f_i]``, once before and once after the change, so the
difference of two holds can be off by up to ``2 f_i``; (2) the arm sags under the load
(Δq ~ 0.05 rad with these gains): the expectation adds ``g(q_after) - g(q_before)`` of the
project's model, whose link inertials differ from franky-sim's by a few percent; (3) 0.1
N·m for what 0.5 s of averaging leaves of the loop's noise. The test also checks that the
signal is much larger than the tolerance on joints 2 and 4, so that "no payload" fails it.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cadelac.deploy.sim_server import free_loopback_address, port_free

CASES = Path(__file__).with_name("franky_sim_cases.py")
FRICTION_LOSS = np.array([1.137, 1.137, 1.137, 1.137, 0.763, 0.44, 0.248])  # [N·m], fr3.xml
G = 9.81


def _require_robot() -> None:
    missing = [m for m in ("franky_sim", "pylibfranka") if importlib.util.find_spec(m) is None]
    if not missing:
        return
    why = f"{', '.join(missing)} not installed (pip install '.[robot]')"
    if os.environ.get("CADELAC_REQUIRE_ROBOT") == "1":
        pytest.fail(why + "; make test requires the robot extra")
    pytest.skip(why)


class _Server:
    def __init__(self, proc: subprocess.Popen[str], host: str, port: int, lines: list[str]):
        self.proc, self.host, self.port, self.lines = proc, host, port, lines

    @property
    def control(self) -> str:
        return f"{self.host}:{self.port}"


@contextlib.contextmanager
def sim_server(*args: str, timeout: float = 120.0) -> Iterator[_Server]:
    """``cadelac sim-server`` in its own process group on a free loopback address."""
    host, port = free_loopback_address()
    cmd = [sys.executable, "-m", "cadelac_cli.main", "sim-server"]
    cmd += ["--host", host, "--port", str(port), *args]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    lines: list[str] = []
    assert proc.stdout is not None
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("sim-server ready"):
                ready.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if not ready.wait(timeout):
            pytest.fail(f"sim-server not ready in {timeout:.0f} s: {''.join(lines)[-2000:]}")
        yield _Server(proc, host, port, lines)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        reader.join(5)


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def _case(*args: str) -> dict[str, Any]:
    p = subprocess.run(
        [sys.executable, str(CASES), *args], capture_output=True, text=True, timeout=300
    )
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-3000:] + p.stderr[-3000:]
    return json.loads(lines[-1].removeprefix("RESULT "))


def expected_extra_gravity(q: np.ndarray, mass: float, com: np.ndarray) -> np.ndarray:
    """``J_c(q)ᵀ m g ẑ`` [N·m]: the joint torques that hold ``mass`` at ``com`` (hand frame)
    against gravity, from the project's Pinocchio FR3 model."""
    from cadelac.robot import NominalModel, get_robot

    nominal = NominalModel(get_robot("fr3"))
    pose = nominal.ee_pose(q)
    J = nominal.ee_jacobian(q)
    r = pose.rotation @ com  # hand origin -> mass, world frame
    skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    J_c = J[:3] - skew @ J[3:]
    return J_c.T @ np.array([0.0, 0.0, mass * G])


def _check_gravity_step(before: dict, after: dict, key: str, mass: float, com: list[float]):
    from cadelac.robot import NominalModel, get_robot

    nominal = NominalModel(get_robot("fr3"))
    qb, qa = np.asarray(before["q"]), np.asarray(after["q"])
    measured = np.asarray(after[key]) - np.asarray(before[key])
    # The sag from q_before to q_after changes the arm's own gravity too (module docstring).
    expected = (
        expected_extra_gravity(qa, mass, np.asarray(com))
        + nominal.gravity(qa)
        - nominal.gravity(qb)
    )
    tol = 2 * FRICTION_LOSS + 0.05 * np.abs(expected) + 0.1
    fmt = lambda a: np.array2string(np.round(a, 2), suppress_small=True)  # noqa: E731
    msg = f"measured {fmt(measured)}, expected {fmt(expected)}, tol {fmt(tol)} [N·m]"
    print(f"{key}: {msg}")  # shown with -rP
    assert np.all(np.abs(measured - expected) <= tol), msg
    # The signal is far above the tolerance where the load acts (joints 2 and 4): a server
    # that ignored the payload would fail the check above.
    assert np.all(np.abs(expected[[1, 3]]) > 2 * tol[[1, 3]]), msg


# --------------------------------------------------------------------------- in-process


def _compiled(mass: float, com: tuple[float, float, float], radius: float = 0.04) -> Any:
    import mujoco
    from franky_sim.mujoco_simulator import MujocoSimulator

    from cadelac.deploy.sim_server import add_payload_body
    from cadelac.robot.payload import Payload

    sim = MujocoSimulator()
    sim.add_robot()
    add_payload_body(sim.worldbody, Payload(mass, com), radius)
    import xml.etree.ElementTree as ET

    return mujoco.MjModel.from_xml_string(ET.tostring(sim.scene, encoding="unicode"))


@pytest.mark.parametrize(
    ("start", "to"),
    [
        ((0.0, (0.0, 0.0, 0.0)), (3.0, (0.02, -0.01, 0.15))),  # pick (CoM off the origin)
        ((3.0, (0.0, 0.0, 0.15)), (0.0, (0.0, 0.0, 0.0))),  # drop
        ((2.0, (0.0, 0.0, 0.15)), (1.3, (0.0, 0.03, 0.05))),
    ],
)
def test_in_place_edit_equals_a_fresh_compile(start: tuple, to: tuple) -> None:
    """The edited model matches one compiled with the new payload, field for field, and so
    do its dynamics (bias forces, mass matrix, the payload's world CoM) at a pose."""
    _require_robot()
    import mujoco

    from cadelac.deploy.sim_server import PayloadBody
    from cadelac.robot.payload import Payload

    edited, fresh = _compiled(*start), _compiled(*to)
    body = PayloadBody(edited, 0.04)
    body.apply(Payload(*to))
    b = body.id
    for name in (
        "body_mass",
        "body_inertia",
        "body_ipos",
        "body_subtreemass",
        "dof_invweight0",
        "body_invweight0",
        "tendon_invweight0",
    ):
        np.testing.assert_allclose(
            getattr(edited, name), getattr(fresh, name), atol=1e-12, err_msg=name
        )
    assert edited.stat.meanmass == pytest.approx(fresh.stat.meanmass, rel=1e-12)
    assert edited.stat.meaninertia == pytest.approx(fresh.stat.meaninertia, rel=1e-12)
    q = np.array([0.2, -0.4, 0.1, -2.1, 0.3, 1.9, 0.5, 0.02, 0.02])
    out = []
    for m in (edited, fresh):
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        out.append((d.qfrc_bias.copy(), full, d.xipos[b].copy()))
    for got, want in zip(out[0], out[1], strict=True):
        np.testing.assert_allclose(got, want, atol=1e-10)
    assert body.payload == Payload(*to)


def test_control_channel_changes_the_mass_in_place() -> None:
    """A ``set`` lands between two steps of the running simulator, in its own model."""
    _require_robot()
    from cadelac.deploy.sim_channel import SimControl
    from cadelac.deploy.sim_server import SimServer, SimServerConfig
    from cadelac.robot.payload import Payload

    host, port = free_loopback_address()
    server = SimServer(SimServerConfig(host=host, port=port, payload_mass=0.3))
    server.start()
    stop = threading.Event()
    stepper = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
    stepper.start()
    try:
        assert server.body is not None
        model = server.body.model
        b = server.body.id
        with SimControl(host, server.config.port) as ctl:
            state = ctl.get()
            assert state["mass"] == pytest.approx(0.3) and model.body_mass[b] == pytest.approx(0.3)
            t0 = state["sim_time"]
            for mass, com in (
                (3.0, (0.0, 0.0, 0.15)),
                (0.0, (0.0, 0.0, 0.0)),
                (2.0, (0.0, 0.0, 0.15)),
            ):
                reply = ctl.set_payload(Payload(mass, com))
                assert reply["sim_time"] > t0  # applied at a later step of the simulation
                t0 = reply["sim_time"]
                assert server.body.model is model  # the same model object, edited
                assert model.body_mass[b] == mass
                np.testing.assert_allclose(model.body_ipos[b], com)
                np.testing.assert_allclose(model.body_inertia[b], 0.4 * mass * 0.04**2)
                assert ctl.get()["mass"] == mass
            from cadelac.deploy.sim_channel import SimChannelError

            with pytest.raises(SimChannelError, match=r"within 0\.5 m"):
                ctl.request({"op": "set", "mass": 1.0, "com": [0.0, 0.0, 0.6]})
            with pytest.raises(SimChannelError, match="mass"):
                ctl.request({"op": "set", "mass": -1.0, "com": [0.0, 0.0, 0.0]})
            assert model.body_mass[b] == 2.0  # refused requests change nothing
    finally:
        stop.set()
        stepper.join(5)
        server.close()
    assert port_free(host, 1337) and port_free(host, server.config.port)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--payload-mass", "-1"], "payload_mass must be >= 0"),
        (["--payload-mass", "nan"], "finite"),
        (["--payload-com", "0.4", "0.4", "0.0"], "within 0.5 m"),
        (["--payload-radius", "0"], "payload_radius"),
        (["--host", "192.168.0.2"], "loopback"),
        (["--port", "99999"], "port"),
        (["port-in-use"], "is in use"),
        (["libfranka-in-use"], "in use"),
    ],
)
def test_bad_input_exits_2(args: list[str], needle: str) -> None:
    """One clear line on stderr, exit code 2, nothing started."""
    _require_robot()
    from typer.testing import CliRunner

    from cadelac_cli.main import app

    host, control_port = free_loopback_address()
    with contextlib.ExitStack() as stack:
        if args == ["port-in-use"]:
            held = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            held.bind((host, 0))
            held.listen(1)
            args = ["--port", str(held.getsockname()[1])]
        elif args == ["libfranka-in-use"]:
            held = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            held.bind((host, 1337))
            held.listen(1)
            args = ["--port", str(control_port)]
        if "--host" not in args:
            args = ["--host", host, *args]
        result = CliRunner().invoke(app, ["sim-server", *args])
    assert result.exit_code == 2, result.output
    err = result.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0], result.stderr
    assert "Traceback" not in result.output


# --------------------------------------------------------------------------- the launcher


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_launcher_starts_and_stops_cleanly(sig: signal.Signals) -> None:
    _require_robot()
    from cadelac.deploy.sim_channel import SimControl

    with sim_server("--payload-mass", "1.3", "--payload-com", "0", "0", "0.05") as srv:
        with SimControl(srv.host, srv.port) as ctl:
            state = ctl.get()
        assert state["mass"] == pytest.approx(1.3)
        assert state["com"] == pytest.approx([0.0, 0.0, 0.05])
        with socket.create_connection((srv.host, 1337), timeout=5):
            pass  # libfranka's port answers
        os.killpg(srv.proc.pid, sig)
        rc = srv.proc.wait(timeout=20)
        time.sleep(0.2)
        assert rc == 0, "".join(srv.lines)
        assert _group_gone(srv.proc.pid)  # nothing of its process group outlives it
        assert any(ln.startswith("sim-server stopped") for ln in srv.lines)
        assert port_free(srv.host, 1337) and port_free(srv.host, 1338)
        assert port_free(srv.host, srv.port)


# --------------------------------------------------------------------------- deploys


@pytest.fixture(scope="module")
def server() -> Iterator[_Server]:
    _require_robot()
    with sim_server() as srv:
        yield srv


def test_loaded_deploy(server: _Server, tmp_path: Path) -> None:
    """``make test``'s franky-sim deploy: pylibfranka, the sim server's channel, the 3 kg pick.

    pick-place's first 6 s (the arm waits at P1 from 3.5 s; 3 kg picked at 5.0 s) with the
    fake inverse-dynamics controller, which does not know the payload, behind stiff gains.
    """
    r = _case("pylibfranka", server.host, "loaded", str(tmp_path), server.control)
    assert r["completed"], r["stop_reason"]
    sim = r["sim_server"]
    assert sim["initial_payload"]["mass"] == 0.0
    changes = sim["payload_changes"]
    assert [c["mass"] for c in changes] == [3.0] and changes[0]["error"] is None
    assert np.isfinite(changes[0]["sim_time"])
    t, mass = np.asarray(r["t"]), np.asarray(r["payload_mass_t"])
    np.testing.assert_array_equal(mass, np.where(t >= 5.0 - 1e-9, 3.0, 0.0))
    w = r["windows"]
    _check_gravity_step(w["before"], w["after"], "tau", 3.0, [0.0, 0.0, 0.15])
    # Synchronisation: the world changed at the loop's event time, not merely a message was
    # sent. The joint-2 torque moves within 0.15 s after 5.0 s (the channel's latency under
    # load, tens of ms, plus the stiff PD's response to the sudden load).
    print(f"onset {r['onset_t']} s")
    assert r["onset_t"] is not None and 5.0 <= r["onset_t"] < 5.15, r["onset_t"]


@pytest.mark.hardware
def test_static_hold_shows_the_payload_gravity(server: _Server) -> None:
    """Raw pylibfranka holds the arm; 3 kg at 0.1 m below the hand is hung on it mid-hold;
    the measured ``tau_J`` rises by ``J_cᵀ m g`` (module docstring for the tolerance)."""
    com = [0.0, 0.0, 0.1]
    r = _case("pylibfranka", server.host, "hold", "-", server.control, "3.0", *map(str, com))
    assert r["server_mass"] == 3.0
    _check_gravity_step(r["before"], r["after"], "tau_J", 3.0, com)


@pytest.mark.hardware
def test_loaded_nominal_deploy(server: _Server, tmp_path: Path) -> None:
    """The nominal MPC (paper gains) through the 3 kg pick: it completes, without setLoad."""
    r = _case("pylibfranka", server.host, "loaded-nominal", str(tmp_path), server.control)
    assert r["completed"], r["stop_reason"]
    assert [c["mass"] for c in r["sim_server"]["payload_changes"]] == [3.0]
    assert np.all(np.asarray(r["position_rmse"]) < 0.2), r["position_rmse"]
    assert r["timing"]["clamped_cycles"] == 0


def test_no_backend_calls_set_load() -> None:
    """The payload stays unknown to the robot: no deploy backend sends libfranka's setLoad."""
    import re

    root = Path(__file__).parents[2] / "cadelac"
    call = re.compile(r"\.(setLoad|set_load)\s*\(")
    offenders = [str(p) for p in root.rglob("*.py") if call.search(p.read_text())]
    assert offenders == []


# --------------------------------------------------------------------------- no franky-sim


@pytest.mark.parametrize(
    ("robot", "control", "needle"),
    [
        ("sim", "127.0.0.1:13370", "network backend on loopback"),
        ("pylibfranka://172.16.0.2", "127.0.0.1:13370", "network backend on loopback"),
        ("pylibfranka://127.0.0.1", "10.0.0.1:13370", "loopback"),
        ("pylibfranka://127.0.0.1", "127.0.0.1", "HOST:PORT"),
        ("pylibfranka://127.0.0.1", "127.0.0.1:0", "HOST:PORT"),
    ],
)
def test_sim_control_is_checked_at_construction(robot: str, control: str, needle: str) -> None:
    from cadelac.deploy import DeployConfig
    from cadelac.errors import ConfigError

    with pytest.raises(ConfigError, match=needle):
        DeployConfig(robot=robot, sim_control=control)


def test_scenario_label_names_a_payload_chosen_outside_the_scenario() -> None:
    from cadelac.deploy import DeployConfig
    from cadelac.deploy.runner import _scenario_label
    from cadelac.robot.payload import NO_PAYLOAD, Payload

    lem = DeployConfig(robot="pylibfranka://127.0.0.1", reference="lemniscate")
    assert _scenario_label(lem, Payload(2.3, (0, 0, 0.05)), True) == "lemniscate-2.3kg"
    assert _scenario_label(lem, NO_PAYLOAD, True) == "lemniscate"
    assert _scenario_label(lem, Payload(2.3, (0, 0, 0.05)), False) == "lemniscate"
    given = DeployConfig(robot="sim", reference="pick-place", payload=(1.0, (0.0, 0.0, 0.1)))
    assert _scenario_label(given, Payload(1.0, (0, 0, 0.1)), False) == "pick-place-1kg"


def test_mass_schedule_follows_the_events() -> None:
    from cadelac.deploy.logs import _mass_schedule
    from cadelac.robot.payload import NO_PAYLOAD, Payload
    from cadelac.scenarios.episode import PayloadEvent

    t = np.arange(0.0, 30.0, 0.02)
    events = (
        PayloadEvent(18.0, Payload(2.0, (0, 0, 0.15))),
        PayloadEvent(5.0, Payload(3.0, (0, 0, 0.15))),  # out of order on purpose
        PayloadEvent(11.5, NO_PAYLOAD),
        PayloadEvent(24.5, NO_PAYLOAD),
    )
    m = _mass_schedule(t, Payload(0.5), events)
    want = np.select([t < 5.0, t < 11.5, t < 18.0, t < 24.5], [0.5, 3.0, 0.0, 2.0], 0.0)
    np.testing.assert_array_equal(m, want)
    np.testing.assert_array_equal(_mass_schedule(t, Payload(0.5), ()), np.full(t.size, 0.5))


def test_payload_sender_never_blocks_and_records_errors() -> None:
    """The loop's callback only queues; a failing channel is recorded, not raised."""
    from cadelac.deploy.sim_channel import PayloadSender, SimChannelError
    from cadelac.robot.payload import Payload

    class SlowBrokenControl:
        def set_payload(self, payload: Payload) -> dict:
            time.sleep(0.2)
            raise SimChannelError("gone")

    sender = PayloadSender(SlowBrokenControl())  # type: ignore[arg-type]
    t0 = time.perf_counter()
    sender(Payload(3.0, (0.0, 0.0, 0.15)))
    sender(Payload(0.0))
    assert time.perf_counter() - t0 < 0.05
    sender.close()
    rec = sender.record()
    assert [r["mass"] for r in rec] == [3.0, 0.0]
    assert all(r["error"] == "gone" for r in rec)


def test_deploy_without_a_sim_server_exits_2(tmp_path: Path) -> None:
    """``--sim-control`` with nothing listening: one line, exit 2, before anything starts."""
    from typer.testing import CliRunner

    from cadelac_cli.main import app

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again below: nothing listens there
    out = tmp_path / "out"
    args = ["deploy", "--robot", "pylibfranka://127.0.0.1", "--controller", "nominal"]
    args += ["--sim-control", f"127.0.0.1:{port}", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    err = result.stderr.strip().splitlines()
    assert len(err) == 1 and "no sim-server control channel" in err[0], result.stderr
    assert not out.exists()
