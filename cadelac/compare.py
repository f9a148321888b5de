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
(:func:`check_results`), and the outputs are rendered into a staging directory and moved
into place only when all of them exist, so a bad input or a full disk leaves the report
directory as it was.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import re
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
from cadelac.results import RESULTS_FILE, RESULTS_FORMAT
from cadelac.results.statistics import (
    DEFAULT_LEVEL,
    DEFAULT_RESAMPLES,
    DEFAULT_SEED,
    bootstrap_mean,
    common_subset,
    paired_reduction,
    select,
)

RESULTS_VERSION = 1
"""Newest ``version`` of ``eval_results.json`` this code reads."""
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


# Names that become file names (scenario, mode) or table rows (controller): no path
# separators, no Markdown/CSV structure, so a hostile file cannot write outside --out.
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")


def _shown(value: Any) -> str:
    """A JSON value as a short phrase for an error line (containers by kind only)."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    text = json.dumps(value)  # null, true, "text", 1.5, NaN: as the file spells them
    return text if len(text) <= 60 else text[:57] + "..."


class _Check:
    """Type checks of one JSON document; every failure names the file and the key path."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, expected: str, value: Any) -> CadelacError:
        return CadelacError(f"{self.path}: '{key}' must be {expected}, got {_shown(value)}")

    def get(self, obj: dict[str, Any], key: str, where: str) -> Any:
        if key not in obj:
            raise CadelacError(f"{self.path}: missing key '{where}{key}'")
        return obj[key]

    def obj(self, obj: dict[str, Any], key: str, where: str = "") -> dict[str, Any]:
        v = self.get(obj, key, where)
        if not isinstance(v, dict):
            raise self.fail(where + key, "an object", v)
        return v

    def string(self, obj: dict[str, Any], key: str, where: str = "", *, name: bool = False) -> str:
        v = self.get(obj, key, where)
        if not isinstance(v, str) or not v:
            raise self.fail(where + key, "a non-empty string", v)
        if name and not _NAME_RE.match(v):
            raise self.fail(where + key, "a name of letters, digits and _.+- (at most 64)", v)
        return v

    def integer(self, obj: dict[str, Any], key: str, where: str = "", *, lo: int = 0) -> int:
        v = self.get(obj, key, where)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise self.fail(where + key, f"an integer >= {lo}", v)
        return v

    def number(self, obj: dict[str, Any], key: str, where: str = "") -> float:
        """A finite number >= 0 (every metric of the format is an RMSE, a time or a mass)."""
        v = self.get(obj, key, where)
        return self._number(v, where + key)

    def _number(self, v: Any, key: str) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(key, "a number", v)
        if not math.isfinite(v):
            raise CadelacError(f"{self.path}: '{key}' is {_shown(v)} (must be a finite number)")
        if v < 0:
            raise self.fail(key, "a number >= 0", v)
        return float(v)

    def numbers(self, obj: dict[str, Any], key: str, n: int, where: str = "") -> list[float]:
        v = self.get(obj, key, where)
        if not isinstance(v, list) or len(v) != n:
            raise self.fail(where + key, f"a list of {n} numbers (one per joint)", v)
        return [self._number(x, f"{where}{key}[{j}]") for j, x in enumerate(v)]


def check_results(res: Any, path: Path) -> dict[str, Any]:
    """Check a loaded ``eval_results.json`` against ``docs/eval_results.md``; return it.

    Every documented key must be present with its type: counts are integers >= 0 (``true``
    is not a count), metrics are finite numbers >= 0 (NaN and inf are refused: a NaN EE
    error would make any controller look best or worst), per-joint lists have one entry
    per name of ``joint_names``, and ``aggregate.diverged <= aggregate.episodes``. The
    scenario, mode and controller must be plain names, because they become file names and
    table rows.

    Raises:
        CadelacError: one line naming ``path`` and the offending key (``aggregate.ee_rmse``,
            ``episodes[2].position_rmse[3]``, ...).
    """
    c = _Check(path)
    if not isinstance(res, dict):
        raise CadelacError(f"{path}: must hold a JSON object (the eval results), got {_shown(res)}")
    if res.get("format") != RESULTS_FORMAT:
        raise CadelacError(f"{path}: not a cadelac eval results file")
    version = c.integer(res, "version", lo=1)
    if version > RESULTS_VERSION:
        raise CadelacError(
            f"{path}: results version {version} is newer than supported {RESULTS_VERSION}; "
            "upgrade cadelac"
        )
    c.string(res, "cadelac_version")
    for key in ("controller", "scenario", "mode"):
        c.string(res, key, name=True)
    c.string(res, "robot")
    if c.get(res, "run_dir", "") is not None:
        c.string(res, "run_dir")
    c.obj(res, "config")
    joints = c.get(res, "joint_names", "")
    if (
        not isinstance(joints, list)
        or not joints
        or not all(isinstance(j, str) and j for j in joints)
    ):
        raise c.fail("joint_names", "a non-empty list of joint names", joints)
    nq = len(joints)

    agg = c.obj(res, "aggregate")
    n_eps = c.integer(agg, "episodes", "aggregate.", lo=1)
    diverged = c.integer(agg, "diverged", "aggregate.")
    if diverged > n_eps:
        raise c.fail("aggregate.diverged", f"<= aggregate.episodes = {n_eps}", diverged)
    c.integer(agg, "fallbacks", "aggregate.")
    for key in ("position_rmse", "velocity_rmse", "residual_rmse", "residual_rms_actual"):
        c.numbers(agg, key, nq, "aggregate.")
    c.number(agg, "ee_rmse", "aggregate.")

    timing = c.obj(res, "timing_ms")
    for part in ("total", "model"):
        t = c.obj(timing, part, "timing_ms.")
        for key in ("p50", "p99", "max", "mean"):
            c.number(t, key, f"timing_ms.{part}.")
        c.integer(t, "deadline_misses", f"timing_ms.{part}.")
    if c.number(timing, "deadline_ms", "timing_ms.") <= 0:
        raise c.fail("timing_ms.deadline_ms", "a period > 0 ms", timing["deadline_ms"])

    for status in c.obj(res, "solver_status"):
        c.integer(res["solver_status"], status, "solver_status.")
    c.number(res, "wall_seconds")

    episodes = c.get(res, "episodes", "")
    if not isinstance(episodes, list) or len(episodes) != n_eps:
        raise c.fail("episodes", f"a list of aggregate.episodes = {n_eps} episodes", episodes)
    for i, ep in enumerate(episodes):
        where = f"episodes[{i}]."
        if not isinstance(ep, dict):
            raise c.fail(where[:-1], "an object", ep)
        c.string(ep, "name", where)
        for key in ("env_id", "traj_id", "samples", "fallbacks"):
            c.integer(ep, key, where)
        c.number(ep, "payload_mass", where)
        if not isinstance(c.get(ep, "diverged", where), bool):
            raise c.fail(where + "diverged", "true or false", ep["diverged"])
        for key in ("position_rmse", "velocity_rmse", "residual_rmse", "residual_rms_actual"):
            c.numbers(ep, key, nq, where)
        c.number(ep, "ee_rmse", where)
    return res


def load_results(dirs: list[Path]) -> list[dict[str, Any]]:
    """Read and check the ``eval_results.json`` of each directory (or file) in ``dirs``.

    Results that share a scenario and mode become one table and must have the same joints;
    one controller may appear once per scenario and mode (a second one would silently
    replace the first).

    Raises:
        CadelacError: a missing, unreadable, non-JSON or malformed file (see
            :func:`check_results`), or results that cannot share a table.
    """
    out = []
    seen: dict[tuple[str, str, str], Path] = {}
    joints: dict[tuple[str, str], tuple[Path, list[str]]] = {}
    for d in dirs:
        f = d / RESULTS_FILE if d.is_dir() else d
        if not f.is_file():
            raise CadelacError(f"{d}: no {RESULTS_FILE} (is it a `cadelac eval` output?)")
        try:
            # NaN and Infinity are not JSON; Python's parser accepts them, check_results
            # refuses them by key.
            res = json.loads(f.read_text(encoding="utf-8"))
        except UnicodeDecodeError as exc:
            raise CadelacError(f"{f}: not valid JSON (not UTF-8 text: {exc.reason})") from None
        except ValueError as exc:
            raise CadelacError(f"{f}: not valid JSON ({exc})") from None
        except OSError as exc:
            raise CadelacError(f"{f}: cannot read it ({exc.strerror or exc})") from None
        check_results(res, f)
        key = (res["scenario"], res["mode"], res["controller"])
        if key in seen:
            raise CadelacError(
                f"{f}: controller '{key[2]}' on {key[0]} ({key[1]}) is also in {seen[key]}; "
                "compare one result per controller and scenario"
            )
        seen[key] = f
        first = joints.setdefault(key[:2], (f, res["joint_names"]))
        if first[1] != res["joint_names"]:
            raise CadelacError(
                f"{f}: joint_names differ from those of {first[0]} for {key[0]} ({key[1]}); "
                "compare results of the same arm"
            )
        res["_dir"] = str(f.parent)
        out.append(res)
    return out


def _check_logs(results: list[dict[str, Any]]) -> None:
    """The ``episodes.h5`` the figures read must be eval logs with :data:`LOG_ARRAYS`."""
    from cadelac.io import open_dataset

    for r in results:
        log = Path(r["_dir"]) / "episodes.h5"
        if log.is_file():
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
    episodes: Sequence[Mapping[str, Any]], key: str
) -> tuple[list[float], list[float], list[float]]:
    """Mean and interval of an episode metric (per joint or scalar) as lists."""
    iv = bootstrap_mean([e[key] for e in episodes])
    return (
        np.atleast_1d(iv.value).tolist(),
        np.atleast_1d(iv.low).tolist(),
        np.atleast_1d(iv.high).tolist(),
    )


def build_tables(results: list[dict[str, Any]]) -> dict[str, list[Table]]:
    """Per scenario: episodes and divergences, residual RMSE, position/velocity RMSE, timing
    and EE reduction tables, each tracking/residual figure on the common subset of episodes
    with its interval (see the module docstring)."""
    by_scn: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in results:
        by_scn[f"{r['scenario']} ({r['mode']})"][r["controller"]] = r
    paper = paper_tables()
    out: dict[str, list[Table]] = {}
    for scn, ctrls in sorted(by_scn.items()):
        joints = [f"q{i + 1}" for i in range(len(next(iter(ctrls.values()))["joint_names"]))]
        names = common_subset({c: r["episodes"] for c, r in ctrls.items()})
        n_max = max(len(r["episodes"]) for r in ctrls.values())
        subset = {c: select(r["episodes"], names) for c, r in ctrls.items()} if names else {}
        note = (
            f"common subset: {len(names)} of {n_max} episodes (none of the {len(ctrls)} "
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
                        float(r["aggregate"]["episodes"]),
                        float(r["aggregate"]["diverged"]),
                        100.0 * r["aggregate"]["diverged"] / r["aggregate"]["episodes"],
                        1e3 * r["aggregate"]["ee_rmse"],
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
                    t.rows[c] = list(r["aggregate"][key])
            tabs.append(t)
        tabs.append(
            Table(
                "controller time",
                ["t_total p50", "t_model p50", "t_total p99", "misses"],
                {
                    c: [
                        r["timing_ms"]["total"]["p50"],
                        r["timing_ms"]["model"]["p50"],
                        r["timing_ms"]["total"]["p99"],
                        float(r["timing_ms"]["total"].get("deadline_misses", 0)),
                    ]
                    for c, r in ctrls.items()
                },
                unit="ms",
                note="percentiles over all control steps of all episodes",
            )
        )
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
                    e = [x["ee_rmse"] for x in subset[c]]
                    base = [x["ee_rmse"] for x in subset["nominal"]]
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
                    a, b = r["aggregate"]["ee_rmse"], ctrls["nominal"]["aggregate"]["ee_rmse"]
                    ee.rows[c] = [1e3 * a, 100.0 * (1.0 - a / b) if b > 0 else 0.0]
            if not names:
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
