"""``cadelac demo``: collect, train, evaluate and compare on small embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cadelac.demo import run_demo
from cadelac.io.paths import check_output_dir
from cadelac_cli.common import check_workers, cli_errors, console


def demo_command(
    out: Annotated[Path, typer.Option(help="Where the demo writes everything.")] = Path(
        "runs/demo"
    ),
    workers: Annotated[int | None, typer.Option(help="Parallel processes.")] = None,
    force: Annotated[bool, typer.Option(help="Recollect the dataset.")] = False,
) -> None:
    """Run the pipeline end to end and print where the report is."""
    with cli_errors():
        check_workers(workers)
        rep = run_demo(check_output_dir(out), workers=workers, force=force, log=console.print)
        console.print(f"report: [bold]{rep.report}[/]", soft_wrap=True)
        console.print(f"open in a browser: [bold]{rep.page}[/]", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)
