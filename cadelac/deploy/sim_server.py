"""``cadelac sim-server``: franky-sim's MuJoCo FR3 on loopback, with a payload on its hand.

franky-sim (the ``robot`` extra) is a second, independently written world: its own MuJoCo
FR3 (``franky_sim/assets/fr3.xml``: link inertials, armature 0.074-0.195 kg·m², damping,
``frictionloss`` 0.25-1.14 N·m) behind the real libfranka protocol at 1 kHz. This module
starts its :class:`~franky_sim.MujocoSimulator` with one robot, served on ``host`` (ports
1337/1338, fixed by libfranka), plus a payload body welded to the hand and a control
channel (:mod:`cadelac.deploy.sim_channel`) on ``host:port`` to change the payload while the
arm moves.

**The payload is physical only.** It is a MuJoCo body, child of the hand body ``hand``
(whose frame is the Pinocchio FR3's ``fr3_hand``: 0.107 m along link 7's z, turned -45°
about it; the project's end-effector frame), with no joint (welded) and no geom (no
collision). Nothing tells the robot's model: libfranka's ``setLoad`` is never sent (franky-sim
would add a load it is told about to its gravity compensation; the deploy backends never
call it, see ``tests/deploy/test_sim_server.py``), so franky-sim keeps compensating the
gravity of the bare arm plus its 0.73 kg hand, as a real FR3 does with an unknown object.

**Inertia model.** A solid sphere of mass ``m`` and radius ``r`` (``--payload-radius``,
default 0.04 m, about a 3 kg steel ball) centred at ``c`` in the hand frame:

    I_c = (2/5) m r² · 1₃   (about its centre, principal axes along the hand frame's)

so the hand link gains ``m`` at ``c`` and the inertia ``I_c + m (|c|² 1₃ - c cᵀ)`` about the
hand frame's origin (MuJoCo does the parallel-axis shift itself, from the body's CoM).

**Changing it in place** (the pick-place events; :meth:`PayloadBody.apply`). Between two
1 ms steps (a pre-step callback in the simulator's thread, so never during ``mj_step``):

1. ``body_mass[b] = m``, ``body_inertia[b] = (2/5) m r² (1, 1, 1)``, ``body_ipos[b] = c``,
   ``body_iquat[b] = (1, 0, 0, 0)``: the body's inertial fields, all four together so that
   mass, CoM and inertia always describe one solid;
2. ``body_sameframe[b] = 0``: the compiler flags a body whose inertial frame coincides with
   its body frame (a CoM at the origin) and ``mj_kinematics`` then copies the body's
   position instead of applying ``body_ipos``; the flag is cleared once at start so that a
   later CoM away from the origin is not silently ignored;
3. ``mj_setConst(m, scratch)``: recomputes the model's fields derived from masses at
   ``qpos0``: ``body_subtreemass``, ``dof_invweight0`` / ``body_invweight0`` /
   ``tendon_invweight0`` (which scale the softness of the constraints: joint friction loss,
   joint limits, the finger coupling) and ``actuator_acc0``. It overwrites the ``MjData``
   it is given, so it gets a scratch one, never the live simulation's;
4. ``stat.meanmass`` (mean body mass) and ``stat.meaninertia`` (mean diagonal of M(qpos0),
   which scales the constraint solver's tolerances) are compile-time statistics that
   ``mj_setConst`` leaves alone: recomputed here by their compiler definitions.

After that the model equals one compiled from scratch with the new payload, field for field
(tested), and the next ``mj_step`` computes the composite inertias, bias forces and
constraints from it (``mj_forward`` derives every dynamic quantity from these fields each
step). The state (``qpos``, ``qvel``) is untouched: the arm feels the change as a real
arm feels an object taken into its gripper.
"""

from __future__ import annotations

import contextlib
import ipaddress
import queue
import random
import socket
import socketserver
import threading
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.deploy.sim_channel import (
    DEFAULT_CONTROL_PORT,
    LIBFRANKA_PORT,
    MAX_LINE,
    check_payload,
)
from cadelac.errors import CadelacError, ConfigError
from cadelac.procs import deferred_interrupts
from cadelac.robot.payload import Payload

PAYLOAD_BODY = "cadelac_payload"
HAND_BODY = "robot0_hand"  # franky-sim prefixes robot i's names with "robot{i}_"
DEFAULT_RADIUS = 0.04  # [m]: a 3 kg steel ball is 0.045 m in radius
APPLY_TIMEOUT_S = 2.0  # [s]: how long a request waits for the simulator to take it
SPHERE_INERTIA = 0.4  # I = (2/5) m r² for a solid sphere


LIBFRANKA_PORTS = (1337, 1338)
"""The robot's command and state ports, fixed by libfranka (so one server per host)."""


def port_free(host: str, port: int) -> bool:
    """Whether a TCP socket can bind ``host:port`` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_loopback_address(attempts: int = 200) -> tuple[str, int]:
    """A loopback host in 127.0.0.0/8 whose libfranka ports are free, and a free control port
    on it: several servers (or other jobs holding 127.0.0.1) can run side by side.

    Raises:
        SimServerError: no such host among ``attempts`` random ones.
    """
    rng = random.Random()
    for _ in range(attempts):
        host = f"127.{rng.randint(20, 250)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        if all(port_free(host, p) for p in LIBFRANKA_PORTS):
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                s.bind((host, 0))
                return host, int(s.getsockname()[1])
    raise SimServerError("no loopback address with libfranka's ports 1337/1338 free")


class SimServerError(CadelacError):
    """The sim server cannot start (franky-sim missing, a port in use)."""


@dataclass(frozen=True)
class SimServerConfig:
    """One sim server.

    Attributes:
        host: IPv4 loopback address for libfranka (ports 1337/1338) and the control channel.
        port: control channel port, in [1024, 65535] (libfranka's own ports are fixed).
        payload_mass: payload at start [kg], in [0, 10].
        payload_com: its centre in the hand frame [m], within 0.5 m of the frame's origin.
        payload_radius: radius of the solid sphere that gives its inertia [m], in (0, 0.2].
        realtime: pace the simulation to 1 kHz of wall time (franky-sim's default); off, it
            steps as fast as it can.
    """

    host: str = "127.0.0.1"
    port: int = bounded(DEFAULT_CONTROL_PORT, ge=1024, le=65535)
    payload_mass: float = bounded(0.0, ge=0.0)
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    payload_radius: float = bounded(DEFAULT_RADIUS, gt=0.0, le=0.2)
    realtime: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
        check_payload(self.payload_mass, self.payload_com)
        try:
            ip = ipaddress.ip_address(self.host)
        except ValueError:
            raise ConfigError(
                f"--host must be an IPv4 loopback address (127.x.y.z), got {self.host!r}"
            ) from None
        if ip.version != 4 or not ip.is_loopback:
            raise ConfigError(
                f"--host must be an IPv4 loopback address (127.x.y.z), got {self.host!r}"
            )

    @property
    def payload(self) -> Payload:
        return Payload(self.payload_mass, self.payload_com)


def sphere_inertia(mass: float, radius: float) -> np.ndarray:
    """Principal inertia [kg·m²] of a solid sphere about its centre: (2/5) m r² (1, 1, 1)."""
    return np.full(3, SPHERE_INERTIA * mass * radius**2)


def add_payload_body(worldbody: ET.Element, payload: Payload, radius: float) -> ET.Element:
    """Weld the payload body to franky-sim's hand in the scene tree (before ``start()``)."""
    hand = next((b for b in worldbody.iter("body") if b.get("name") == HAND_BODY), None)
    if hand is None:
        raise SimServerError(f"franky-sim's scene has no body {HAND_BODY!r}")
    body = ET.SubElement(hand, "body", name=PAYLOAD_BODY)
    ET.SubElement(
        body,
        "inertial",
        mass=repr(payload.mass),
        pos=" ".join(repr(c) for c in payload.com),
        diaginertia=" ".join(repr(float(v)) for v in sphere_inertia(payload.mass, radius)),
    )
    return body


class PayloadBody:
    """The payload body of a compiled model, edited in place (module docstring, 1-4)."""

    def __init__(self, model: Any, radius: float) -> None:
        import mujoco

        self._mj = mujoco
        self.model = model
        self.radius = radius
        self.id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
        if self.id < 0:
            raise SimServerError(f"the model has no body {PAYLOAD_BODY!r}")
        self._scratch = mujoco.MjData(model)  # mj_setConst overwrites the data it is given
        model.body_sameframe[self.id] = 0  # step 2: always apply body_ipos

    @property
    def payload(self) -> Payload:
        b = self.id
        com = self.model.body_ipos[b]
        return Payload(
            float(self.model.body_mass[b]), (float(com[0]), float(com[1]), float(com[2]))
        )

    def apply(self, payload: Payload) -> None:
        """Make the body a solid sphere of ``payload.mass`` at ``payload.com``."""
        m, b = self.model, self.id
        m.body_mass[b] = payload.mass
        m.body_inertia[b] = sphere_inertia(payload.mass, self.radius)
        m.body_ipos[b] = payload.com
        m.body_iquat[b] = (1.0, 0.0, 0.0, 0.0)
        self._mj.mj_setConst(m, self._scratch)
        self._update_statistics()

    def _update_statistics(self) -> None:
        """``stat.meanmass`` and ``stat.meaninertia`` by the compiler's definitions."""
        m, d = self.model, self._scratch
        m.stat.meanmass = float(np.mean(m.body_mass[1:])) if m.nbody > 1 else 0.0
        d.qpos[:] = m.qpos0
        self._mj.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        self._mj.mj_fullM(m, d, full)
        m.stat.meaninertia = float(np.mean(np.diag(full))) if m.nv else 1.0

    def describe(self) -> dict[str, Any]:
        b = self.id
        return {
            "mass": float(self.model.body_mass[b]),
            "com": [float(v) for v in self.model.body_ipos[b]],
            "inertia": [float(v) for v in self.model.body_inertia[b]],
            "radius": self.radius,
        }


class _Change:
    """A payload change waiting for the simulator's thread."""

    def __init__(self, payload: Payload) -> None:
        self.payload = payload
        self.done = threading.Event()
        self.sim_time = float("nan")


class _ControlServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = False  # a port held by a live listener must be refused, not shared

    def __init__(self, address: tuple[str, int], sim: SimServer) -> None:
        self.sim = sim
        super().__init__(address, _ControlHandler)


class _ControlHandler(socketserver.StreamRequestHandler):
    server: _ControlServer

    def handle(self) -> None:
        import json

        self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while True:
            try:
                line = self.rfile.readline(MAX_LINE + 1)
            except OSError:
                return
            if not line:
                return
            try:
                reply = self.server.sim.handle(json.loads(line))
            except (ValueError, CadelacError) as exc:
                reply = {"ok": False, "error": str(exc)}
            try:
                self.wfile.write((json.dumps(reply) + "\n").encode())
            except OSError:
                return


class SimServer:
    """franky-sim's MuJoCo simulator with a payload and a control channel.

    :meth:`start` binds every port first (a port in use is a :class:`ConfigError`), then
    starts the simulation; :meth:`serve` steps it until SIGINT/SIGTERM; :meth:`close` frees
    everything. One process, no children: stopping it leaves nothing behind.
    """

    def __init__(self, config: SimServerConfig) -> None:
        self.config = config
        self.steps = 0
        self.body: PayloadBody | None = None
        self._pending: queue.Queue[_Change] = queue.Queue()
        self._control: _ControlServer | None = None
        self._control_thread: threading.Thread | None = None
        self._sim: Any = None
        self._server: Any = None
        self._running = False

    @property
    def sim_time(self) -> float:
        """Simulated time since start [s]: 1 ms per step."""
        return self.steps * 1e-3

    def start(self) -> None:
        """Bind the control channel and libfranka's ports, build the scene, start stepping.

        Raises:
            SimServerError: franky-sim is not installed.
            ConfigError: a port already in use.
        """
        try:
            import franky_sim
            from franky_sim.mujoco_simulator import MujocoSimulator
        except ImportError:
            raise SimServerError(
                "the sim server needs franky-sim: pip install 'cadelac[robot]'"
            ) from None
        cfg = self.config
        try:
            self._control = _ControlServer((cfg.host, cfg.port), self)
        except OSError as exc:
            raise ConfigError(
                f"control port {cfg.host}:{cfg.port} is in use ({exc.strerror or exc}); "
                "pass another --port"
            ) from None
        try:
            sim = MujocoSimulator()
            sim.init()
            self._sim = sim
            sim.add_robot()
            add_payload_body(sim.worldbody, cfg.payload, cfg.payload_radius)
            server = franky_sim.SimulationServer(sim, hostname_candidates=[cfg.host])
            try:
                server.init()
            except OSError:
                raise ConfigError(
                    f"libfranka's ports {LIBFRANKA_PORT}/{LIBFRANKA_PORT + 1} on {cfg.host} are "
                    "in use (another franky-sim or sim-server?); pass another --host 127.x.y.z"
                ) from None
            self._server = server
            self.body = PayloadBody(sim.model, cfg.payload_radius)
            self.body.apply(cfg.payload)  # the same fields the schedule edits, from the start
            sim.register_pre_step_callback(self._pre_step)
        except BaseException:
            self.close()
            raise
        self._control_thread = threading.Thread(
            target=self._control.serve_forever,
            kwargs={"poll_interval": 0.1},
            name="cadelac-sim-control",
            daemon=True,
        )
        self._control_thread.start()

    def _pre_step(self, sim: Any) -> None:
        # In the simulator's thread, between two mj_step: the one place the model may change.
        self.steps += 1
        while True:
            try:
                change = self._pending.get_nowait()
            except queue.Empty:
                return
            assert self.body is not None
            self.body.apply(change.payload)
            change.sim_time = self.sim_time
            change.done.set()

    def handle(self, request: Any) -> dict[str, Any]:
        """Answer one control request (module :mod:`~cadelac.deploy.sim_channel`)."""
        if not isinstance(request, dict):
            raise ConfigError("a request must be a JSON object")
        op = request.get("op")
        if op == "get":
            return self._state()
        if op == "set":
            change = _Change(check_payload(request.get("mass"), request.get("com")))
            self._pending.put(change)
            if not change.done.wait(APPLY_TIMEOUT_S):
                return {"ok": False, "error": "the simulator did not step within 2 s"}
            return {**self._state(), "sim_time": change.sim_time}
        raise ConfigError(f"unknown op {op!r} (get, set)")

    def _state(self) -> dict[str, Any]:
        assert self.body is not None
        return {"ok": True, **self.body.describe(), "sim_time": self.sim_time}

    def describe(self) -> str:
        c, p = self.config, self.config.payload
        return (
            f"libfranka at {c.host} (ports {LIBFRANKA_PORT}/{LIBFRANKA_PORT + 1}), control at "
            f"{c.host}:{c.port}; payload {p.mass:g} kg at {list(p.com)} m in the hand frame "
            f"(solid sphere, r = {c.payload_radius:g} m)"
        )

    def serve(self, should_stop: Callable[[], bool]) -> None:
        """Step the simulation (1 kHz, paced unless ``realtime`` is off) until ``should_stop``."""
        self._running = True
        realtime = self.config.realtime
        while self._running and not should_stop():
            self._server.run_once(realtime)

    def close(self) -> None:
        """Stop the control channel and franky-sim's servers; idempotent."""
        self._running = False
        if self._control is not None:
            if self._control_thread is not None:
                self._control.shutdown()
                self._control_thread.join(5.0)
            self._control.server_close()
            self._control = None
        if self._server is not None:
            try:
                self._server.cleanup()
            finally:
                self._server = None
        if self._sim is not None and not self._sim.is_cleaned_up:
            with contextlib.suppress(RuntimeError):
                self._sim.cleanup()
        self._sim = None


def run_sim_server(config: SimServerConfig, on_ready: Callable[[str], None]) -> None:
    """Start the server, call ``on_ready`` with its description, serve until SIGINT/SIGTERM.

    Signals are held and checked between steps (:func:`~cadelac.procs.deferred_interrupts`),
    so the stop never lands inside ``mj_step`` or a socket call; then every socket closes.
    """
    with deferred_interrupts() as held:
        server = SimServer(config)
        try:
            server.start()
            on_ready(server.describe())
            server.serve(lambda: held.signum is not None)
        finally:
            server.close()
        held.signum = None  # the signal asked for exactly this stop
