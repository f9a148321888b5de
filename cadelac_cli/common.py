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


def load_yaml_config(path: Path | None) -> dict[str, Any]:
    """Read a YAML config file (``safe_load``); ``None`` gives an empty dict."""
    if path is None:
        return {}
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"config file {path} must hold a mapping of keys, got {type(data).__name__}"
        )
    return data
