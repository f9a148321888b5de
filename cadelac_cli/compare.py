"""``cadelac compare``: the paper's tables and figures from evaluation outputs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table as RichTable

from cadelac.compare import HTML_FILE, compare
from cadelac.io.paths import check_output_dir
from cadelac.report.gl import probe_backend
from cadelac.report.videos import VideoPlan
from cadelac_cli.common import cli_errors, console


def compare_command(
    dirs: Annotated[list[Path], typer.Argument(help="Directories written by `cadelac eval`.")],
    out: Annotated[Path, typer.Option(help="Report directory.")] = Path("runs/compare"),
    figures: Annotated[bool, typer.Option(help="Also draw PNG figures.")] = True,
    side_by_side: Annotated[
        str | None,
        typer.Option(
            help="Render these controllers side by side on each scenario's showcase episode "
            "into the report, e.g. nominal,cadelac (needs offscreen OpenGL)."
        ),
    ] = None,
    videos: Annotated[
        bool, typer.Option(help="Embed the videos `cadelac eval --video` left in the dirs.")
    ] = True,
) -> None:
    """Tables (Markdown, CSV, console), figures and one self-contained report.html comparing
    controllers per scenario."""
    with cli_errors():
        pair = tuple(c.strip() for c in side_by_side.split(",")) if side_by_side else ()
        plan = VideoPlan(side_by_side=pair, embed_eval_videos=videos)
        out_dir = check_output_dir(out)
        if pair:
            probe_backend()
        tables, report = compare(dirs, out_dir, figures=figures, videos=plan)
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
        console.print(f"page: [bold]{report.parent / HTML_FILE}[/]", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("compare")(compare_command)
