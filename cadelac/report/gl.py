"""An offscreen OpenGL context for MuJoCo on a machine without a display.

MuJoCo's Python renderer picks its OpenGL platform from ``MUJOCO_GL`` when ``mujoco`` is
first imported; every ``cadelac`` command imports it long before it renders, so this module
creates the context itself: ``egl`` (Mesa's or a GPU driver's EGL: software rendering on a
server with no GPU) unless ``MUJOCO_GL=osmesa`` asks for OSMesa. A failure says which
system package brings the library.
"""

from __future__ import annotations

import ctypes.util
import gc
import os
import sys
from typing import Any

from cadelac.errors import CadelacError

BACKENDS = ("egl", "osmesa")
LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}
"""The shared library each backend loads (as ``ctypes.util.find_library`` names it)."""
PACKAGES = {
    "egl": "libegl1 and libegl-mesa0 (Debian/Ubuntu: apt-get install libegl1 libegl-mesa0)",
    "osmesa": "libosmesa6 (Debian/Ubuntu: apt-get install libosmesa6)",
}


class RenderBackendError(CadelacError):
    """No OpenGL backend works for offscreen rendering."""


def backend_name() -> str:
    """The backend to use: ``MUJOCO_GL`` when it names one of :data:`BACKENDS`, else egl.

    Raises:
        RenderBackendError: ``MUJOCO_GL`` names a backend that needs a display.
    """
    name = os.environ.get("MUJOCO_GL", "").strip().lower()
    if name in ("", "egl"):
        return "egl"
    if name == "osmesa":
        return "osmesa"
    raise RenderBackendError(
        f"MUJOCO_GL={name} cannot render offscreen without a display; "
        "unset it or set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
    )


def gl_context(width: int, height: int) -> Any:
    """A current offscreen context of ``width`` x ``height`` pixels (call ``.free()``).

    Raises:
        RenderBackendError: the backend's library is missing or cannot make a context,
            naming the package to install.
    """
    name = backend_name()
    if ctypes.util.find_library(LIBRARIES[name]) is None:
        raise RenderBackendError(
            f"no working OpenGL backend for offscreen rendering (MUJOCO_GL={name}: "
            f"lib{LIBRARIES[name]} not found); install {PACKAGES[name]}"
        )
    hook = sys.unraisablehook
    try:
        if name == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
        ctx = GLContext(width, height)
        ctx.make_current()
    except Exception as exc:  # ImportError, OSError, PyOpenGL's errors: all "no backend"
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        # A half-built context's __del__ fails too; that is the same error, not news.
        sys.unraisablehook = lambda _: None
        try:
            del exc
            gc.collect()
        finally:
            sys.unraisablehook = hook
        raise RenderBackendError(
            f"no working OpenGL backend for offscreen rendering (MUJOCO_GL={name}: {reason}); "
            f"install {PACKAGES[name]}"
        ) from None
    return ctx


def probe_backend() -> None:
    """Make (and free) a tiny context: fail early, before hours of work that end in a video.

    Raises:
        RenderBackendError: as :func:`gl_context`.
    """
    gl_context(16, 16).free()
