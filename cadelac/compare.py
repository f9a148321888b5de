"""``compare``: the paper's tables and figures from any set of evaluation outputs.

Reads ``eval_results.json`` (and ``episodes.h5`` for the figures) of each directory, groups
them by scenario, and writes ``report.md``, ``*.csv`` tables, PNG figures
(:mod:`cadelac.report.figures`) and ``report.html``, one self-contained page with the
tables, figures and rollout videos (:mod:`cadelac.report.html`, :mod:`cadelac.report.videos`).

Controllers are compared on the same episodes only: per scenario, the *common subset* of
episodes that every compared controller ran without diverging
(:func:`cadelac.results.statistics.common_subset`). Every tracking and residual figure is the
mean over that subset with its 95 % percentile-bootstrap interval (seeded, so a report is
reproducible); a table of episodes and divergences per controller gives the subset's size and
the all-episodes end-effector error beside it. End-effector RMSE reduction against the
nominal MPC is ``100 (1 - mean e_ctrl / mean e_nominal)`` [%] on the subset, with a *paired*
bootstrap interval. A controller is marked best in a column (``**bold**`` in Markdown, ``*``
in CSV) only where its interval lies wholly below the next best's: overlapping intervals mark
nobody.

Every results file is checked against ``docs/eval_results.md`` before anything is written
(:meth:`cadelac.results.EvalResults.load`), and the outputs are rendered into a staging
directory and moved into place only when all of them exist, so a bad input or a full disk
leaves the report directory as it was.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import shutil
import tempfile
from collections import defaultdict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cadelac.errors import CadelacError
from cadelac.io.atomic import commit
from cadelac.report.figures import make_figures
from cadelac.report.html import HtmlTable
from cadelac.report.page import HTML_FILE, training_curves, write_report_html
from cadelac.report.videos import VideoPlan, report_videos
from cadelac.results import EpisodeResult, EvalResults
from cadelac.results.statistics import (
    DEFAULT_LEVEL,
    DEFAULT_RESAMPLES,
    DEFAULT_SEED,
    bootstrap_mean,
    common_subset,
    paired_reduction,
    select,
)

LOG_ARRAYS = ("tau_pred", "ee_pos", "ee_ref")
"""Extra arrays of ``episodes.h5`` that the figures draw."""


@dataclass
class Table:
    """One table of a scenario: a row of values per controller, optionally with intervals.

    Attributes:
        low, high: per controller the interval's bounds, column by column (empty: no
            intervals, and then the best value is marked whatever the spread).
        note: a line printed under the title (the subset the values are computed on).
        ranked: only the first ``ranked`` columns get a best mark (None: all).
    """

    title: str
    columns: list[str]
    rows: dict[str, list[float]]  # controller -> values
    lower_is_better: bool = True
    unit: str = ""
    paper_rows: dict[str, list[float]] = field(default_factory=dict)
    excluded: set[str] = field(default_factory=set)  # controllers never marked best
    ranked: int | None = None
    low: dict[str, list[float]] = field(default_factory=dict)
    high: dict[str, list[float]] = field(default_factory=dict)
    note: str = ""

    def __post_init__(self) -> None:
        self.paper_rows = {k: v for k, v in self.paper_rows.items() if isinstance(v, list)}

    def has_interval(self, controller: str) -> bool:
        return controller in self.low and controller in self.high

    def best(self) -> list[str | None]:
        """Best controller per column, or None. With intervals, the best value is marked only
        when its interval separates from the runner-up's (lies wholly below it, or above for
        ``lower_is_better=False``); a single controller then has nothing to beat."""
        out: list[str | None] = []
        sign = 1.0 if self.lower_is_better else -1.0
        for j in range(len(self.columns)):
            if self.ranked is not None and j >= self.ranked:
                out.append(None)
                continue
            vals = {
                k: v[j]
                for k, v in self.rows.items()
                if np.isfinite(v[j]) and k not in self.excluded
            }
            if not vals:
                out.append(None)
                continue
            order = sorted(vals, key=lambda k: sign * vals[k])
            first = order[0]
            if not any(self.has_interval(k) for k in order):
                out.append(first)
            elif len(order) < 2 or not all(self.has_interval(k) for k in order[:2]):
                out.append(None)
            elif self.lower_is_better:
                out.append(first if self.high[first][j] < self.low[order[1]][j] else None)
            else:
                out.append(first if self.low[first][j] > self.high[order[1]][j] else None)
        return out


def load_results(dirs: list[Path]) -> list[EvalResults]:
    """Read and check the ``eval_results.json`` of each directory (or file) in ``dirs``.

    Results that share a scenario and mode become one table and must have the same joints;
    one controller may appear once per scenario and mode (a second one would silently
    replace the first).

    Raises:
        CadelacError: a missing, unreadable, non-JSON or malformed file (see
            :meth:`EvalResults.from_json`), or results that cannot share a table.
    """
    out = []
    seen: dict[tuple[str, str, str], Path | None] = {}
    joints: dict[tuple[str, str], tuple[Path | None, tuple[str, ...]]] = {}
    for d in dirs:
        res = EvalResults.load(d)
        f = res.source
        if res.key in seen:
            raise CadelacError(
                f"{f}: controller '{res.controller}' on {res.scenario} ({res.mode}) is also in "
                f"{seen[res.key]}; compare one result per controller and scenario"
            )
        seen[res.key] = f
        first = joints.setdefault(res.key[:2], (f, res.joint_names))
        if first[1] != res.joint_names:
            raise CadelacError(
                f"{f}: joint_names differ from those of {first[0]} for {res.scenario} "
                f"({res.mode}); compare results of the same arm"
            )
        out.append(res)
    return out


def _log_path(r: EvalResults) -> Path | None:
    """The ``episodes.h5`` beside a result read from a file."""
    return None if r.directory is None else r.directory / "episodes.h5"


def _check_logs(results: list[EvalResults]) -> None:
    """The ``episodes.h5`` the figures read must be eval logs with :data:`LOG_ARRAYS`."""
    from cadelac.io import open_dataset

    for r in results:
        log = _log_path(r)
        if log is not None and log.is_file():
            with open_dataset(log) as ds:
                missing = [k for k in LOG_ARRAYS if k not in ds.array_names]
            if missing:
                raise CadelacError(
                    f"{log}: lacks array(s) {', '.join(missing)}; is it a `cadelac eval` log? "
                    "(--no-figures skips the figures)"
                )


def paper_tables() -> dict[str, Any]:
    return json.loads(resources.files("cadelac").joinpath("paper/tables.json").read_text())


_INTERVAL_NOTE = (
    f"mean and {round(100 * DEFAULT_LEVEL)} % bootstrap interval over episodes "
    f"({DEFAULT_RESAMPLES} resamples, seed {DEFAULT_SEED})"
)


def _subset_means(
    episodes: Sequence[EpisodeResult], key: str
) -> tuple[list[float], list[float], list[float]]:
    """Mean and interval of an episode metric (per joint or scalar) as lists."""
    iv = bootstrap_mean([e.metric(key) for e in episodes])
    return (
        np.atleast_1d(iv.value).tolist(),
        np.atleast_1d(iv.low).tolist(),
        np.atleast_1d(iv.high).tolist(),
    )


def _loop_table(ctrls: Mapping[str, EvalResults]) -> Table | None:
    """The 1 kHz loop's real-time figures of deploys (``deploy.timing``, from
    :func:`cadelac.deploy.logs.loop_timing`); None unless every result is a deploy."""
    timings = {c: r.extra.get("deploy", {}).get("timing") for c, r in ctrls.items()}
    if not timings or any(
        not isinstance(t, Mapping) or "cycles" not in t for t in timings.values()
    ):
        return None

    def num(t: Mapping[str, Any], *path: str) -> float:
        v: Any = t
        for p in path:
            v = v.get(p, math.nan) if isinstance(v, Mapping) else math.nan
        return float(v) if isinstance(v, int | float) else math.nan

    return Table(
        "deploy loop real-time",
        [
            "cycles",
            "missed",
            "late",
            "jitter std [ms]",
            "jitter p99 [ms]",
            "ff age p50 [ms]",
            "ff age p99 [ms]",
            "ff age max [ms]",
            "faded",
        ],
        {
            c: [
                num(t, "cycles"),
                num(t, "missed_cycles"),
                num(t, "late_cycles"),
                num(t, "jitter_ms", "std"),
                num(t, "jitter_ms", "p99_abs_dev"),
                num(t, "feedforward_age_ms", "p50"),
                num(t, "feedforward_age_ms", "p99"),
                num(t, "feedforward_age_ms", "max"),
                num(t, "faded_cycles"),
            ]
            for c, t in timings.items()
            if t is not None
        },
        ranked=0,
        note="missed: robot-clock steps over one period; late: wall periods over 1.5 ms; "
        "jitter: |period - 1 ms|; ff age: the MPC feed-forward's age while tracking",
    )


def build_tables(results: Sequence[EvalResults]) -> dict[str, list[Table]]:
    """Per scenario: episodes and divergences, residual RMSE, position/velocity RMSE, timing
    and EE reduction tables, each tracking/residual figure on the common subset of episodes
    with its interval (see the module docstring)."""
    by_scn: dict[str, dict[str, EvalResults]] = defaultdict(dict)
    for r in results:
        by_scn[f"{r.scenario} ({r.mode})"][r.controller] = r
    paper = paper_tables()
    out: dict[str, list[Table]] = {}
    for scn, ctrls in sorted(by_scn.items()):
        joints = [f"q{i + 1}" for i in range(next(iter(ctrls.values())).nq)]
        names = common_subset({c: r.episodes for c, r in ctrls.items()})
        n_max = max(len(r.episodes) for r in ctrls.values())
        subset = {c: select(r.episodes, names) for c, r in ctrls.items()} if names else {}
        # One common episode has no spread to resample: its values are shown, without an
        # interval, and none is marked best (a zero-width "interval" would separate any two).
        single = len(names) == 1
        note = (
            f"common subset: 1 of {n_max} episodes (none of the {len(ctrls)} controllers "
            "diverged in it): that episode's values, no interval, nothing marked best"
            if single
            else f"common subset: {len(names)} of {n_max} episodes (none of the {len(ctrls)} "
            f"controllers diverged in them); {_INTERVAL_NOTE}"
            if names
            else "no episode that every controller finished: means over each controller's "
            "own episodes, diverged ones included (no interval, no comparison)"
        )
        tabs = [
            Table(
                "episodes and divergence",
                ["episodes", "diverged", "diverged [%]", "EE RMSE, all episodes [mm]"],
                {
                    c: [
                        float(r.aggregate.episodes),
                        float(r.aggregate.diverged),
                        100.0 * r.aggregate.diverged_fraction,
                        1e3 * r.aggregate.ee_rmse,
                    ]
                    for c, r in ctrls.items()
                },
                ranked=0,
                note=f"the common subset below: {len(names)} of {n_max} episodes",
            )
        ]
        for title, key, unit in (
            ("residual-torque RMSE", "residual_rmse", "N·m"),
            ("position tracking RMSE", "position_rmse", "rad"),
            ("velocity tracking RMSE", "velocity_rmse", "rad/s"),
        ):
            t = Table(title, joints, {}, unit=unit, note=note)
            for c, r in ctrls.items():
                if names:
                    t.rows[c], t.low[c], t.high[c] = _subset_means(subset[c], key)
                else:
                    t.rows[c] = list(getattr(r.aggregate, key))
            tabs.append(t)
        tabs.append(
            Table(
                "controller time",
                ["t_total p50", "t_model p50", "t_total p99", "misses"],
                {
                    c: [
                        r.timing.total.p50,
                        r.timing.model.p50,
                        r.timing.total.p99,
                        float(r.timing.total.deadline_misses),
                    ]
                    for c, r in ctrls.items()
                },
                unit="ms",
                note="percentiles over all control steps of all episodes",
            )
        )
        loop = _loop_table(ctrls)
        if loop is not None:
            tabs.append(loop)
        # The paper's rows beside ours: the simulation study for chirp, the (hardware)
        # pick-and-place experiment for pick-place.
        sources = {
            "chirp": ("sim_residual_torque_rmse", "sim_tracking_rmse"),
            "pick-place": ("real_pickplace_residual_torque_rmse", "real_pickplace_tracking_rmse"),
        }.get(scn.split(" ", 1)[0])
        if sources is not None:
            for t, rows in zip(
                tabs[1:4],
                (
                    paper[sources[0]],
                    paper[sources[1]]["position"],
                    paper[sources[1]]["velocity"],
                ),
                strict=True,
            ):
                t.paper_rows = {k: v for k, v in rows.items() if isinstance(v, list)}
        if not names:
            for t in tabs:
                t.excluded = set(ctrls)  # nothing is comparable
        if single:
            for t in tabs[1:4]:
                t.low.clear()
                t.high.clear()
                t.excluded = set(ctrls)
        if "nominal" in ctrls:
            ee = Table(
                "end-effector RMSE and reduction vs nominal MPC",
                ["EE RMSE [mm]", "reduction [%]"],
                {},
                ranked=1,
                note=note,
            )
            for c, r in ctrls.items():
                if names:
                    e = [x.ee_rmse for x in subset[c]]
                    base = [x.ee_rmse for x in subset["nominal"]]
                    mm = bootstrap_mean(1e3 * np.asarray(e))
                    red = (
                        paired_reduction(e, base)
                        if float(np.mean(base)) > 0.0
                        else bootstrap_mean(np.zeros(len(e)))
                    )
                    ee.rows[c] = [float(mm.value), 100.0 * float(red.value)]
                    ee.low[c] = [float(mm.low), 100.0 * float(red.low)]
                    ee.high[c] = [float(mm.high), 100.0 * float(red.high)]
                else:
                    a, b = r.aggregate.ee_rmse, ctrls["nominal"].aggregate.ee_rmse
                    ee.rows[c] = [1e3 * a, 100.0 * (1.0 - a / b) if b > 0 else 0.0]
            if single:
                ee.low.clear()
                ee.high.clear()
            if not names or single:
                ee.excluded = set(ctrls)
            tabs.append(ee)
        out[scn] = tabs
    return out


def _fmt(v: float) -> str:
    return f"{v:.4g}" if np.isfinite(v) else "—"


def _cell(t: Table, c: str, j: int) -> str:
    v = t.rows[c][j]
    if t.has_interval(c) and np.isfinite(v):
        return f"{_fmt(v)} ({_fmt(t.low[c][j])}–{_fmt(t.high[c][j])})"
    return _fmt(v)


def write_markdown(
    tables: dict[str, list[Table]],
    path: Path,
    figures: list[str],
    videos: Sequence[str] = (),
) -> None:
    lines = ["# CaDeLaC comparison", ""]
    for scn, tabs in tables.items():
        lines += [f"## {scn}", ""]
        for t in tabs:
            unit = f" [{t.unit}]" if t.unit else ""
            lines += [f"### {t.title}{unit}", ""]
            if t.note:
                lines += [f"_{t.note}_", ""]
            lines += [
                "| controller | " + " | ".join(t.columns) + " |",
                "|---" * (len(t.columns) + 1) + "|",
            ]
            best = t.best()
            for c in sorted(t.rows):
                cells = [
                    f"**{_cell(t, c, j)}**" if best[j] == c else _cell(t, c, j)
                    for j in range(len(t.columns))
                ]
                lines.append(f"| {c} | " + " | ".join(cells) + " |")
            for c, vals in t.paper_rows.items():
                lines.append(f"| paper: {c} | " + " | ".join(_fmt(v) for v in vals) + " |")
            lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    if videos:
        lines += ["", "## Videos", ""] + [f"- [{Path(v).stem}]({v})" for v in videos]
    lines += [
        "",
        f"The same with the figures and videos inside one page: [{HTML_FILE}]({HTML_FILE})",
    ]
    path.write_text("\n".join(lines) + "\n")


def write_csv(tables: dict[str, list[Table]], out_dir: Path) -> list[Path]:
    """One CSV per scenario: per table its title and unit, a header, one row per controller
    (a best value carries a ``*``), then, for tables with intervals, the rows
    ``CONTROLLER low`` and ``CONTROLLER high``."""
    paths = []
    for scn, tabs in tables.items():
        slug = scn.replace(" ", "_").replace("(", "").replace(")", "")
        p = out_dir / f"{slug}.csv"
        with p.open("w", newline="") as f:
            w = csv.writer(f)
            for t in tabs:
                w.writerow([t.title, t.unit])
                w.writerow(["controller", *t.columns])
                best = t.best()
                for c, vals in sorted(t.rows.items()):
                    w.writerow(
                        [c] + [f"{v:.6g}{'*' if best[j] == c else ''}" for j, v in enumerate(vals)]
                    )
                for c in sorted(t.rows):
                    if t.has_interval(c):
                        w.writerow([f"{c} low"] + [f"{v:.6g}" for v in t.low[c]])
                        w.writerow([f"{c} high"] + [f"{v:.6g}" for v in t.high[c]])
                for c, vals in t.paper_rows.items():
                    w.writerow([f"paper:{c}", *vals])
                w.writerow([])
        paths.append(p)
    return paths


def html_tables(tabs: Sequence[Table]) -> list[HtmlTable]:
    """The tables of a scenario as the HTML page shows them (cells as in Markdown)."""
    out = []
    for t in tabs:
        best = t.best()
        unit = f" [{t.unit}]" if t.unit else ""
        out.append(
            HtmlTable(
                title=t.title + unit,
                columns=list(t.columns),
                rows=[
                    (
                        c,
                        [_cell(t, c, j) for j in range(len(t.columns))],
                        [best[j] == c for j in range(len(t.columns))],
                    )
                    for c in sorted(t.rows)
                ],
                note=t.note,
                paper_rows=[(c, [_fmt(v) for v in vals]) for c, vals in t.paper_rows.items()],
            )
        )
    return out


@contextlib.contextmanager
def _write_errors(out_dir: Path) -> Iterator[None]:
    try:
        yield
    except OSError as e:
        where = e.filename or out_dir
        reason = e.strerror or str(e)
        code = f" (errno {e.errno})" if e.errno is not None else ""
        raise CadelacError(f"{where}: cannot write the report: {reason}{code}") from None


def compare(
    dirs: list[Path],
    out_dir: Path,
    *,
    figures: bool = True,
    videos: VideoPlan | None = None,
) -> tuple[dict[str, list[Table]], Path]:
    """Check every input, then write ``report.md``, ``report.html``, the CSVs and
    (``figures``) the PNGs; ``videos`` says which rollout videos the page embeds (default:
    those ``cadelac eval --video`` left in the evaluation directories) and which
    side-by-side ones to render (:mod:`cadelac.report.videos`).

    The outputs are rendered into a staging directory inside ``out_dir`` and renamed into
    place once all exist; on any error the staging directory is removed (and ``out_dir``
    too, when this call created it), so nothing half-written is left.

    Raises:
        CadelacError: a bad input (see :func:`load_results`), or ``out_dir`` cannot be
            written (naming the path and the reason, e.g. no space left on device).
    """
    results = load_results(dirs)
    tables = build_tables(results)
    plan = videos or VideoPlan()
    if figures or plan.side_by_side:
        _check_logs(results)
    plan.check(results)
    created = not out_dir.exists()
    with _write_errors(out_dir):
        out_dir.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".compare-", dir=out_dir))
        try:
            figs = make_figures(results, stage) if figures else []
            clips = report_videos(results, stage, plan)
            write_csv(tables, stage)
            write_markdown(
                tables,
                stage / "report.md",
                [str(f.path) for f in figs],
                [v.path.name for v in clips if v.path.parent == stage],
            )
            write_report_html(
                {scn: html_tables(tabs) for scn, tabs in tables.items()},
                figs,
                clips,
                training_curves(results),
                stage / HTML_FILE,
                intro=f"Tables: {_INTERVAL_NOTE}; bold: an interval wholly below the next best's.",
            )
            # Published only once every output rendered; each rename is durable.
            for p in sorted(stage.iterdir()):
                commit(p, out_dir / p.name)
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            if created:
                with contextlib.suppress(OSError):
                    out_dir.rmdir()
            raise
        shutil.rmtree(stage, ignore_errors=True)
    return tables, out_dir / "report.md"
