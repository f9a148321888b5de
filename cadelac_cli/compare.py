"""``cadelac compare``: the paper's tables and figures from evaluation outputs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table as RichTable

from cadelac.compare import compare
from cadelac.io.paths import check_output_dir
from cadelac_cli.common import cli_errors, console


def compare_command(
    dirs: Annotated[list[Path], typer.Argument(help="Directories written by `cadelac eval`.")],
    out: Annotated[Path, typer.Option(help="Report directory.")] = Path("runs/compare"),
    figures: Annotated[bool, typer.Option(help="Also draw PNG figures.")] = True,
) -> None:
    """Tables (Markdown, CSV, console) and figures comparing controllers per scenario."""
    with cli_errors():
        tables, report = compare(dirs, check_output_dir(out), figures=figures)
        for scn, tabs in tables.items():
            for t in tabs:
                rt = RichTable(
                    title=escape(f"{scn}: {t.title}" + (f" [{t.unit}]" if t.unit else ""))
                )
                rt.add_column("controller", style="bold")
                for c in t.columns:
                    rt.add_column(escape(c), justify="right")
                best = t.best()
                for c, vals in sorted(t.rows.items()):
                    rt.add_row(
                        c,
                        *(
                            f"[green]{v:.4g}[/]" if best[j] == c else f"{v:.4g}"
                            for j, v in enumerate(vals)
                        ),
                    )
                console.print(rt)
        console.print(f"report: [bold]{report}[/]", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("compare")(compare_command)
