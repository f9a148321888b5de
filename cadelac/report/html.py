"""One self-contained HTML page of a comparison: tables, figures and videos inside it.

Figures (PNG) and videos (MP4, GIF) are embedded as base64 ``data:`` URIs and the style
sheet is inline, so the single file opens offline in any browser, with no server, and can
be mailed or archived as it is. The page holds no script. Its structure, which the
browser test reads: a ``<section class="scenario">`` per scenario with its
``<table class="results">`` tables, ``<figure>`` images and ``<video>`` elements.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

MIME = {".png": "image/png", ".gif": "image/gif", ".mp4": "video/mp4", ".webm": "video/webm"}

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 0 auto; max-width: 1400px; padding: 1em 2em;
       color: #1d232b; background: #fbfbfc; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 2px solid #cfd6de; padding-bottom: 0.2em;
margin-top: 2em; }
h3 { margin-bottom: 0.3em; } p.note { color: #5a6470; font-style: italic; margin: 0.2em 0 0.5em; }
nav a { margin-right: 1em; }
table.results { border-collapse: collapse; margin: 0.3em 0 1.2em; font-size: 0.9em; }
table.results th, table.results td { border: 1px solid #d5dbe1; padding: 0.25em 0.6em;
text-align: right; }
table.results th:first-child, table.results td:first-child { text-align: left; }
table.results thead th { background: #eef1f5; }
div.tablewrap { overflow-x: auto; }
table.results td { white-space: nowrap; }
table.results td.best { font-weight: bold; background: #e5f4e8; }
table.results tr.paper td { color: #6a737d; font-style: italic; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #e3e7eb; }
figcaption { color: #5a6470; font-size: 0.9em; }
video { max-width: 100%; background: #000; }
"""


@dataclass(frozen=True)
class HtmlTable:
    """A table as the page shows it.

    Attributes:
        rows: (label, cells, best) per row; ``best[j]`` marks cell ``j`` best.
        paper_rows: (label, cells) of the paper's values, shown in italics, never marked.
    """

    title: str
    columns: list[str]
    rows: list[tuple[str, list[str], list[bool]]]
    note: str = ""
    paper_rows: list[tuple[str, list[str]]] = field(default_factory=list)


@dataclass(frozen=True)
class Media:
    """A figure or a video file and its caption."""

    path: Path
    caption: str = ""


@dataclass
class Section:
    title: str
    tables: list[HtmlTable] = field(default_factory=list)
    figures: list[Media] = field(default_factory=list)
    videos: list[Media] = field(default_factory=list)


def data_uri(path: Path) -> str:
    """``data:<mime>;base64,...`` of a file (the MIME type from its suffix)."""
    mime = MIME.get(path.suffix.lower(), "application/octet-stream")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _table(t: HtmlTable) -> str:
    e = html.escape
    head = "".join(f"<th>{e(c)}</th>" for c in ["controller", *t.columns])
    body = []
    for label, cells, best in t.rows:
        tds = "".join(
            f'<td class="best">{e(c)}</td>' if b else f"<td>{e(c)}</td>"
            for c, b in zip(cells, best, strict=True)
        )
        body.append(f"<tr><td>{e(label)}</td>{tds}</tr>")
    for label, cells in t.paper_rows:
        tds = "".join(f"<td>{e(c)}</td>" for c in cells)
        body.append(f'<tr class="paper"><td>paper: {e(label)}</td>{tds}</tr>')
    note = f'<p class="note">{e(t.note)}</p>' if t.note else ""
    return (
        f'<h3>{e(t.title)}</h3>{note}<table class="results"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def _video(v: Media) -> str:
    e = html.escape
    if v.path.suffix.lower() == ".gif":
        media = f'<img class="video" src="{data_uri(v.path)}" alt="{e(v.caption)}">'
    else:
        mime = MIME.get(v.path.suffix.lower(), "video/mp4")
        media = (
            f'<video controls loop muted playsinline preload="auto">'
            f'<source src="{data_uri(v.path)}" type="{mime}"></video>'
        )
    return f"<figure>{media}<figcaption>{e(v.caption)}</figcaption></figure>"


def _anchor(title: str) -> str:
    return "s-" + "".join(ch if ch.isalnum() else "-" for ch in title.lower())


def write_html(path: Path, title: str, sections: Sequence[Section], *, intro: str = "") -> None:
    """Write the page (UTF-8) to ``path``; every figure and video file is read into it."""
    e = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{e(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{e(title)}</h1>",
    ]
    if intro:
        parts.append(f'<p class="note">{e(intro)}</p>')
    parts.append(
        "<nav>"
        + "".join(f'<a href="#{_anchor(s.title)}">{e(s.title)}</a>' for s in sections)
        + "</nav>"
    )
    for s in sections:
        parts.append(f'<section class="scenario" id="{_anchor(s.title)}"><h2>{e(s.title)}</h2>')
        parts.extend(_video(v) for v in s.videos)
        parts.extend(_table(t) for t in s.tables)
        for f in s.figures:
            parts.append(
                f'<figure><img src="{data_uri(f.path)}" alt="{e(f.caption or f.path.stem)}">'
                f"<figcaption>{e(f.caption or f.path.stem)}</figcaption></figure>"
            )
        parts.append("</section>")
    parts.append("</body></html>")
    path.write_text("\n".join(parts) + "\n", encoding="utf-8")
