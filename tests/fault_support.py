"""Helpers of the fault-injection tests: start the CLI in a subprocess, wait for a file,
find a process's children, tell whether a process is still running."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _default_sigint() -> None:
    """In the child, before exec: SIGINT back to its default disposition. A test suite
    started in the background (``nohup``, ``cmd &`` without job control) inherits SIGINT
    *ignored*, Python then installs no KeyboardInterrupt handler, and a simulated Ctrl-C
    would silently do nothing; a terminal's cadelac never starts that way."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_cli(args: Sequence[str], cwd: Path) -> subprocess.Popen[str]:
    """``cadelac ARGS`` in its own session (so a test can signal its whole process group,
    as a terminal's Ctrl-C does), with SIGINT at its default and piped output."""
    script = Path(sys.executable).with_name("cadelac")  # the installed entry point
    cmd = [str(script)] if script.is_file() else [sys.executable, "-m", "cadelac_cli.main"]
    env = dict(os.environ, COLUMNS="200", PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [*cmd, *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_default_sigint,
    )


def start_python(code: str, cwd: Path) -> subprocess.Popen[str]:
    """``python -c CODE`` like :func:`start_cli` (for a run with a fault patched in)."""
    env = dict(os.environ, COLUMNS="200", PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_default_sigint,
    )


def wait_until(
    proc: subprocess.Popen[str], ready: Callable[[], bool], timeout: float = 60.0
) -> None:
    """Poll ``ready`` every few ms; fail if ``proc`` exits first or time runs out."""
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"process exited early ({proc.returncode}):\n{out}\n{err}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("timed out waiting for the fault point")
        time.sleep(0.005)


def running(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie (a dead process nobody reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(entry.name))
    return out


def live_children(pid: int) -> list[int]:
    """The running children of ``pid``."""
    return [c for c in children(pid) if running(c)]


def assert_all_end(pids: Sequence[int], within: float = 5.0) -> None:
    deadline = time.monotonic() + within
    while any(running(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = [p for p in pids if running(p)]
    for p in alive:  # do not leave them behind for the next test
        os.kill(p, signal.SIGKILL)
    assert not alive, f"processes {alive} outlived their parent"


def finish(proc: subprocess.Popen[str], timeout: float = 60.0) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err
