"""``report.html`` of a comparison: its sections in order, from what ``compare`` made.

One section per scenario (sorted by name, as in ``report.md``): its videos first (a
controller is judged first by watching it), then its tables, then its figures; last, the
training loss curves of the runs the controllers were built from. The page itself is
:func:`cadelac.report.html.write_html`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from cadelac.report.figures import FigureFile
from cadelac.report.html import HtmlTable, Media, Section, write_html
from cadelac.report.videos import VideoFile
from cadelac.results import EvalResults

HTML_FILE = "report.html"
LOSS_CURVE_FILE = "loss_curve.png"
"""The training curve a run directory holds (``cadelac.training.loop`` draws it; named here
so the report need not import torch)."""


def training_curves(results: Sequence[EvalResults]) -> list[Path]:
    """The ``loss_curve.png`` of every trained run the results name (each once)."""
    seen: list[Path] = []
    for r in results:
        if not r.run_dir:
            continue
        run = Path(r.run_dir)
        run = run if run.is_dir() else run.parent  # a checkpoint file names its run's folder
        png = run / LOSS_CURVE_FILE
        if png.is_file() and png not in seen:
            seen.append(png)
    return seen


def write_report_html(
    tables: Mapping[str, list[HtmlTable]],
    figures: Sequence[FigureFile],
    videos: Sequence[VideoFile],
    training: Sequence[Path],
    path: Path,
    *,
    intro: str = "",
) -> None:
    """Write the page of the module docstring to ``path``."""
    sections = {scn: Section(scn, tables=list(tabs)) for scn, tabs in tables.items()}
    for f in figures:
        sections.setdefault(f.scenario, Section(f.scenario)).figures.append(
            Media(f.path, f.caption)
        )
    for v in videos:
        sections.setdefault(v.scenario, Section(v.scenario)).videos.append(Media(v.path, v.caption))
    ordered = [sections[k] for k in sorted(sections)]
    if training:
        ordered.append(
            Section(
                "training",
                figures=[
                    Media(p, f"Loss per epoch of {p.parent}: the fit, each prior and validation.")
                    for p in training
                ],
            )
        )
    write_html(path, "CaDeLaC comparison", ordered, intro=intro)
