"""Shared CLI plumbing: the console, error mapping and small option helpers.

Every command body runs inside :func:`cli_errors`, which turns a
:class:`~cadelac.errors.CadelacError` (a user mistake) into one red line and exit code 2,
with no stack trace; Ctrl-C exits with 130.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
import yaml
from rich.console import Console
from rich.markup import escape

from cadelac.config import load_yaml, yaml_problem
from cadelac.errors import CadelacError, ConfigError
from cadelac.executors import Executor, make_executor

console = Console()
# soft_wrap: error lines stay whole (copyable, greppable) instead of hard-wrapped at 80 columns.
err_console = Console(stderr=True, soft_wrap=True)


@contextlib.contextmanager
def cli_errors() -> Iterator[None]:
    """Map user errors to exit code 2 and a clear message."""
    try:
        yield
    except CadelacError as exc:
        err_console.print(f"[bold red]error:[/] {exc}")
        raise typer.Exit(code=2) from None
    except KeyboardInterrupt as exc:
        # The library says what it kept (e.g. the finished episodes and how to resume).
        msg = str(exc)
        err_console.print("[yellow]interrupted[/]" + (f": {escape(msg)}" if msg else ""))
        raise typer.Exit(code=130) from None


SET_HELP = "Config key KEY=VALUE (dotted for nested keys, e.g. sim.q_noise_std=0.001); repeatable."


WORLD_HELP = (
    "Simulated world: realistic (the arm's armature, friction, joint and torque limits, sensor "
    "noise; the default) or ideal (rigid bodies only, the project's first world)."
)

MAX_WORKERS = 1024


def check_workers(workers: int | None) -> int | None:
    """``--workers``: ``None`` (the command's default) or 1..MAX_WORKERS processes."""
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers must be >= 1 and <= {MAX_WORKERS}, got {workers}")
    return workers


EXECUTOR_HELP = (
    "Where the tasks run: process (a process pool on this machine), inline (this process, "
    "one task after another: for debugging) or ray (a Ray cluster with --ray-address, else a "
    "local Ray instance; needs the ray extra). Results are the same on every executor."
)
RAY_ADDRESS_HELP = (
    "Ray cluster to run on with --executor ray: HOST:PORT of its head (what `ray start "
    "--head` prints), ray://HOST:PORT (Ray Client) or auto. Without it a local Ray instance "
    "is started for the run."
)


def cli_executor(name: str, workers: int | None, ray_address: str | None) -> Executor:
    """The executor of ``--executor``, ``--workers`` and ``--ray-address`` (not started).

    Raises:
        ConfigError: an unknown executor, ``--ray-address`` without ``--executor ray``, a
            malformed address or worker count.
    """
    check_workers(workers)
    if ray_address is not None and name != "ray":
        raise ConfigError(f"--ray-address needs --executor ray (got --executor {name})")
    options: dict[str, Any] = {"address": ray_address} if ray_address is not None else {}
    return make_executor(name, workers=workers, **options)


COMMAND_SECTIONS = ("collect", "train", "eval", "deploy")
"""Top-level keys of a config file shared by several commands (each reads its own)."""


def shipped_configs() -> dict[str, Path]:
    """Configs that ship with the package (``cadelac/configs/NAME.yaml``), by name."""
    import cadelac

    folder = Path(cadelac.__file__).parent / "configs"
    return {p.stem: p for p in sorted(folder.glob("*.yaml"))}


def config_layers(
    path: Path | None, sets: list[str] | None, section: str | None = None
) -> dict[str, Any]:
    """``--config FILE`` (its ``section`` where it has command sections) with
    ``--set KEY=VALUE`` items merged on top (nested mappings)."""
    from cadelac.config import merge, parse_sets

    return merge(load_yaml_config(path, section), parse_sets(sets or []))


def load_yaml_config(path: Path | None, section: str | None = None) -> dict[str, Any]:
    """Read a YAML config file (safe loader); ``None`` gives an empty dict.

    ``path`` may also be the name of a shipped config (``paper-literal``). A file whose
    top-level keys are all command names (``collect:``, ``train:``, ``eval:``, ``deploy:``)
    serves several commands: ``section`` picks this command's part (empty when absent).
    """
    if path is None:
        return {}
    shipped = shipped_configs()
    if not path.is_file() and str(path) in shipped:
        path = shipped[str(path)]
    if not path.is_file():
        names = ", ".join(shipped) or "none"
        raise ConfigError(f"config file {path} does not exist (shipped configs: {names})")
    try:
        data = load_yaml(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {yaml_problem(exc)}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {path} cannot be read ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"config file {path} must hold a mapping of keys, got {type(data).__name__}"
        )
    if section is not None and data and set(data) <= set(COMMAND_SECTIONS):
        part = data.get(section) or {}
        if not isinstance(part, dict):
            raise ConfigError(f"config file {path}: section '{section}' must be a mapping")
        return part
    return data
