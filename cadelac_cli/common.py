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

from cadelac.config import load_yaml
from cadelac.errors import CadelacError, ConfigError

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
    except KeyboardInterrupt:
        err_console.print("[yellow]interrupted[/]")
        raise typer.Exit(code=130) from None


SET_HELP = "Config key KEY=VALUE (dotted for nested keys, e.g. sim.q_noise_std=0.001); repeatable."


MAX_WORKERS = 1024


def check_workers(workers: int | None) -> int | None:
    """``--workers``: ``None`` (the command's default) or 1..MAX_WORKERS processes."""
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers must be >= 1 and <= {MAX_WORKERS}, got {workers}")
    return workers


def config_layers(path: Path | None, sets: list[str] | None) -> dict[str, Any]:
    """``--config FILE`` with ``--set KEY=VALUE`` items merged on top (nested mappings)."""
    from cadelac.config import merge, parse_sets

    return merge(load_yaml_config(path), parse_sets(sets or []))


def load_yaml_config(path: Path | None) -> dict[str, Any]:
    """Read a YAML config file (``safe_load``); ``None`` gives an empty dict."""
    if path is None:
        return {}
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = load_yaml(path.read_text())
    except yaml.YAMLError as exc:
        # The first line of PyYAML's message (the problem and its position) is the useful one.
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where else ""
        problem = getattr(exc, "problem", None) or "malformed"
        raise ConfigError(f"config file {path} is not valid YAML: {problem}{at}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {path} cannot be read ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"config file {path} must hold a mapping of keys, got {type(data).__name__}"
        )
    return data
