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


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", help="Print the version and exit."),
) -> None:
    """Collect data, train, evaluate, compare and deploy CaDeLaC controllers."""
    if version:
        from cadelac import __version__

        typer.echo(__version__)
        raise typer.Exit()


def _register() -> None:
    # Each command module exposes a function ``register(app)`` that adds its command.
    import importlib

    for name in ("collect", "train", "eval", "compare", "deploy", "demo"):
        try:
            module = importlib.import_module(f"cadelac_cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"cadelac_cli.{name}":
                continue  # command not built yet
            raise
        module.register(app)


_register()

if __name__ == "__main__":
    app()
