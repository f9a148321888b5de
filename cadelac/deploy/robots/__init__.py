"""Robot backends of ``cadelac deploy`` behind one interface, selected by a URL.

``sim`` (in-process MuJoCo), ``pylibfranka://HOST`` (FR3),
``franky://HOST`` (FR3 through franky's C++ impedance tracker), ``panda-py://HOST``
(original Panda, libfranka 0.9).
"""

from __future__ import annotations

import ipaddress
import socket
from typing import Any, NamedTuple

from cadelac.deploy.robots.base import JointCommand, Robot, RobotError, RobotState
from cadelac.deploy.safety import SafetyConfig
from cadelac.errors import ConfigError
from cadelac.robot.spec import RobotSpec

BACKENDS: tuple[str, ...] = ("sim", "pylibfranka", "franky", "panda-py")
NETWORK_BACKENDS: tuple[str, ...] = ("pylibfranka", "franky", "panda-py")
DEFAULT_ARM: dict[str, str] = {"pylibfranka": "fr3", "franky": "fr3", "panda-py": "panda"}
"""The arm each network backend drives unless ``--arm`` says otherwise."""


class RobotURL(NamedTuple):
    backend: str
    host: str  # "" for in-process backends


def parse_robot_url(url: str) -> RobotURL:
    """``"sim"`` / ``"BACKEND://HOST"`` → (backend, host)."""
    url = url.strip()
    if url == "sim":
        return RobotURL(url, "")
    backend, sep, host = url.partition("://")
    if not sep or backend not in NETWORK_BACKENDS or not host or "/" in host:
        raise ConfigError(
            f"--robot must be sim or one of {', '.join(b + '://HOST' for b in NETWORK_BACKENDS)}, "
            f"got {url!r}"
        )
    return RobotURL(backend, host)


def is_loopback(host: str) -> bool:
    """Whether ``host`` resolves to a loopback address only (no real robot can be there)."""
    if not host:
        return True
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    addrs = {info[4][0] for info in infos}
    return bool(addrs) and all(ipaddress.ip_address(str(a)).is_loopback for a in addrs)


def make_robot(url: RobotURL, spec: RobotSpec, safety: SafetyConfig, **options: Any) -> Robot:
    """Build (not connect) the backend. ``options`` go to the backend's constructor
    (``kp``/``kd`` for franky, ``realtime``/``payload``/``q0`` for sim, ...)."""
    if url.backend == "sim":
        from cadelac.deploy.robots.sim import SimRobot

        return SimRobot(spec, safety, **options)
    if url.backend == "pylibfranka":
        from cadelac.deploy.robots.libfranka import LibfrankaRobot

        return LibfrankaRobot(spec, safety, host=url.host, **options)
    if url.backend == "franky":
        from cadelac.deploy.robots.franky_tracker import FrankyRobot

        return FrankyRobot(spec, safety, host=url.host, **options)
    if url.backend == "panda-py":
        from cadelac.deploy.robots.pandapy import PandaPyRobot

        return PandaPyRobot(spec, safety, host=url.host, **options)
    raise ConfigError(f"unknown robot backend {url.backend!r}")


__all__ = [
    "BACKENDS",
    "DEFAULT_ARM",
    "JointCommand",
    "Robot",
    "RobotError",
    "RobotState",
    "RobotURL",
    "is_loopback",
    "make_robot",
    "parse_robot_url",
]
