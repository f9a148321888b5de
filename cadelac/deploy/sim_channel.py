"""The sim-server's control channel: a line of JSON per request over loopback TCP.

``cadelac sim-server`` (:mod:`cadelac.deploy.sim_server`) serves two things on one loopback
address: franky-sim's libfranka protocol (port 1337, fixed by libfranka) and this channel
(``--port``). Through it the *world* is changed, never the robot's model: it is how the
person next to a real arm would hang a weight on the hand. libfranka's ``setLoad`` is not
involved, so the robot's gravity compensation does not know the payload.

Protocol (UTF-8, one JSON object per line each way; the server answers every line):

* ``{"op": "get"}`` → ``{"ok": true, "mass": m, "com": [x, y, z], "sim_time": t, ...}``
* ``{"op": "set", "mass": m, "com": [x, y, z]}`` → the same, once the simulator has applied
  the change between two of its 1 ms steps (``sim_time`` is the step it took effect at);
* anything else → ``{"ok": false, "error": "..."}``.

Synchronisation with a deploy: the deploy loop knows when its tracking phase starts (after
its approach and settle phases) and when each of the reference's payload events falls; it
calls :class:`PayloadSender` at those cycles, which sends a ``set`` without blocking the
1 kHz loop. A schedule on the server relative to a start signal would need the same message
and would duplicate the event times; this keeps one clock (the loop's) and one source of
events (the scenario's).
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from cadelac.errors import CadelacError, ConfigError
from cadelac.robot.payload import Payload

LIBFRANKA_PORT = 1337
"""libfranka's command port (its gripper uses 1338); libfranka has no option to change it."""
DEFAULT_CONTROL_PORT = 13370
MAX_PAYLOAD_MASS = 10.0  # [kg]: beyond any Franka's rated 3 kg, room for sim experiments
MAX_PAYLOAD_COM = 0.5  # [m] from the hand frame's origin (Euclidean distance)
REQUEST_TIMEOUT_S = 5.0
MAX_LINE = 4096  # [bytes]: a request is far shorter; a longer line is refused, not buffered


class SimChannelError(CadelacError):
    """The control channel is unreachable, or refused a request."""


def check_payload(mass: Any, com: Any) -> Payload:
    """A payload a user (or a request) gives the sim server, checked.

    Raises:
        ConfigError: a mass that is not a finite number in [0, 10] kg, a CoM that is not
            three finite numbers, or one farther than 0.5 m from the hand frame's origin.
    """
    if isinstance(mass, bool) or not isinstance(mass, int | float) or not math.isfinite(mass):
        raise ConfigError(f"payload mass must be a finite number [kg], got {mass!r}")
    if not 0.0 <= mass <= MAX_PAYLOAD_MASS:
        raise ConfigError(f"payload mass must be in [0, {MAX_PAYLOAD_MASS:g}] kg, got {mass:g}")
    if (
        not isinstance(com, Sequence)
        or isinstance(com, str)
        or len(com) != 3
        or any(
            isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c)
            for c in com
        )
    ):
        raise ConfigError(f"payload centre of mass must be 3 finite numbers [m], got {com!r}")
    dist = math.sqrt(sum(float(c) ** 2 for c in com))
    if dist > MAX_PAYLOAD_COM:
        raise ConfigError(
            f"payload centre of mass must lie within {MAX_PAYLOAD_COM:g} m of the hand frame, "
            f"got {[float(c) for c in com]} ({dist:.3f} m)"
        )
    return Payload(float(mass), (float(com[0]), float(com[1]), float(com[2])))


def parse_control_address(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` of a sim-server's control channel; the host must be loopback.

    Raises:
        ConfigError: not ``HOST:PORT``, a port outside [1, 65535], a non-loopback host.
    """
    from cadelac.deploy.robots import is_loopback

    host, sep, port = text.strip().rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"sim control address must be HOST:PORT (port 1-65535), got {text!r}")
    if not is_loopback(host):
        raise ConfigError(f"sim control address must be on loopback (a simulator), got {host!r}")
    return host, int(port)


class SimControl:
    """A blocking client of one sim server's control channel (one connection)."""

    def __init__(self, host: str, port: int, timeout: float = REQUEST_TIMEOUT_S) -> None:
        self.host, self.port = host, port
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as exc:
            raise SimChannelError(
                f"no sim-server control channel at {host}:{port} ({exc.strerror or exc}); "
                "start `cadelac sim-server` first"
            ) from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._file = self._sock.makefile("rb")
        self._lock = threading.Lock()

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send one request and return the server's answer.

        Raises:
            SimChannelError: the connection failed, or the server refused the request.
        """
        with self._lock:
            try:
                self._sock.sendall((json.dumps(message) + "\n").encode())
                line = self._file.readline(MAX_LINE)
            except OSError as exc:
                raise SimChannelError(f"sim-server {self.host}:{self.port}: {exc}") from None
        if not line:
            raise SimChannelError(f"sim-server {self.host}:{self.port} closed the connection")
        try:
            reply = json.loads(line)
        except ValueError:
            raise SimChannelError(
                f"sim-server {self.host}:{self.port} sent a malformed answer"
            ) from None
        if not isinstance(reply, dict) or not reply.get("ok"):
            why = reply.get("error") if isinstance(reply, dict) else reply
            raise SimChannelError(f"sim-server {self.host}:{self.port} refused: {why}")
        return reply

    def get(self) -> dict[str, Any]:
        """The server's payload now: ``mass``, ``com``, ``sim_time`` and the body's fields."""
        return self.request({"op": "get"})

    def set_payload(self, payload: Payload) -> dict[str, Any]:
        """Change the payload; returns once the simulator has applied it."""
        return self.request({"op": "set", "mass": payload.mass, "com": list(payload.com)})

    def close(self) -> None:
        for c in (self._file, self._sock):
            with contextlib.suppress(OSError):
                c.close()

    def __enter__(self) -> SimControl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class SentPayload:
    """One payload change: when the loop asked for it and when the simulator applied it."""

    payload: Payload
    wall_requested: float  # [s] perf_counter
    wall_acknowledged: float = math.nan  # [s] perf_counter
    sim_time: float = math.nan  # [s] of the server's simulation when it took effect
    error: str | None = None


@dataclass
class PayloadSender:
    """The deploy loop's ``on_payload``: hands each change to a thread that sends it.

    Calling it only puts the payload on a queue (microseconds), so a payload event never
    costs the 1 kHz loop a cycle; the thread sends it and waits for the acknowledgement.
    ``sent`` records every change, in order, with its acknowledgement or error.
    """

    control: SimControl
    sent: list[SentPayload] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._queue: queue.Queue[SentPayload | None] = queue.Queue()
        self._thread = threading.Thread(
            target=self._run, name="cadelac-payload-sender", daemon=True
        )
        self._thread.start()

    def __call__(self, payload: Payload) -> None:
        item = SentPayload(payload, time.perf_counter())
        self.sent.append(item)
        self._queue.put(item)

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            try:
                reply = self.control.set_payload(item.payload)
                item.sim_time = float(reply.get("sim_time", math.nan))
            except SimChannelError as exc:
                item.error = str(exc)
            item.wall_acknowledged = time.perf_counter()

    def close(self, timeout: float = REQUEST_TIMEOUT_S) -> None:
        """Send what is queued (up to ``timeout``), then stop the thread."""
        self._queue.put(None)
        self._thread.join(timeout)

    def record(self) -> list[dict[str, Any]]:
        """The changes as plain data (``latency_ms``: request to acknowledgement)."""
        return [
            {
                "mass": s.payload.mass,
                "com": list(s.payload.com),
                "sim_time": s.sim_time,
                "latency_ms": (s.wall_acknowledged - s.wall_requested) * 1e3,
                "error": s.error,
            }
            for s in self.sent
        ]
