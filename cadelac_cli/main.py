"""Entry point of the ``cadelac`` command: composes the per-command modules."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="cadelac",
    help="Context-aware residual DeLaN + MPC for torque-controlled arms.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _print_version(value: bool) -> None:
    if value:
        from cadelac import __version__

        typer.echo(f"cadelac {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False,
        "--version",
        help="Print the version and exit.",
        is_eager=True,
        callback=_print_version,
    ),
) -> None:
    """Collect data, train, evaluate, compare and deploy CaDeLaC controllers."""


def _register() -> None:
    # Each command module exposes a function ``register(app)`` that adds its command.
    import importlib

    for name in (
        "collect",
        "train",
        "eval",
        "compare",
        "benchmark",
        "render",
        "deploy",
        "sim_server",
        "demo",
    ):
        importlib.import_module(f"cadelac_cli.{name}").register(app)


_register()

if __name__ == "__main__":
    app()
