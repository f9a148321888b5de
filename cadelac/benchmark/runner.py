"""``benchmark``: every cell of a spec through one executor, cached, then one report.

Layout of the output directory::

    OUT/cells/<scenario>/<label>_s<seed>_<key>/   a cell: what `cadelac eval` writes, and
        cell.json                                 its identity, written last: the cell is done
    OUT/report/ (OUT/report/seed_<s>/ for several seeds)  what `cadelac compare` writes
    OUT/benchmark.json                            the cells of the last run, with their status

A cell is run by :func:`cadelac.evaluate.evaluate` into its own directory, named by its key
(:mod:`cadelac.benchmark.cells`); its episodes run on the executor, and each finished
episode is stored at once. A cell whose ``cell.json`` exists is skipped; an interrupted cell
resumes from its stored episodes (nothing is lost, nothing runs twice). Every file is
written atomically, so a run killed at any point leaves either a whole file or none.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cadelac import __version__
from cadelac.benchmark.cells import Cell
from cadelac.compare import compare
from cadelac.errors import RunDirError
from cadelac.evaluate import evaluate
from cadelac.executors import Executor
from cadelac.io.atomic import write_text_atomic
from cadelac.procs import WorkerDiedError, deferred_interrupts
from cadelac.results import RESULTS_FILE
from cadelac.robot import get_robot
from cadelac.scenarios import make_episodes

CELL_FILE = "cell.json"
SUMMARY_FILE = "benchmark.json"


def episode_count(cell: Cell) -> int:
    """How many episodes the cell runs (its scenario's episodes; built, not estimated)."""
    c = cell.config
    return len(make_episodes(c.scenario, get_robot(c.robot), c.scenario_config))


def cell_dir(out: Path, cell: Cell) -> Path:
    return out / "cells" / cell.dirname


def is_done(out: Path, cell: Cell) -> bool:
    """Whether the cell finished in an earlier run (its ``cell.json`` matches its key)."""
    path = cell_dir(out, cell) / CELL_FILE
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return (
        isinstance(stored, dict)
        and stored.get("key") == cell.key
        and (cell_dir(out, cell) / RESULTS_FILE).is_file()
    )


@dataclass
class CellOutcome:
    cell: Cell
    episodes: int
    status: str = "pending"  # cached | ran
    seconds: float = 0.0
    aggregate: dict[str, Any] = field(default_factory=dict)


@dataclass
class BenchmarkResult:
    out: Path
    outcomes: list[CellOutcome]
    reports: list[Path]
    seconds: float


def _relabel(results_path: Path, label: str) -> dict[str, Any]:
    """The report names the row by ``controller``: the cell's label (atomic rewrite)."""
    data = json.loads(results_path.read_text(encoding="utf-8"))
    if data.get("controller") != label:
        data["controller"] = label
        write_text_atomic(results_path, json.dumps(data, indent=2), hidden=True, error=RunDirError)
    return data


def run_cell(
    out: Path,
    cell: Cell,
    executor: Executor,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) one cell; its results, relabelled. Idempotent."""
    d = cell_dir(out, cell)
    if not (d / RESULTS_FILE).is_file():  # else finished, only its cell.json was missing
        evaluate(cell.config, d, executor=executor, on_progress=on_progress)
    with deferred_interrupts():
        data = _relabel(d / RESULTS_FILE, cell.label)
        doc = {
            "key": cell.key,
            "cadelac_version": __version__,
            "label": cell.label,
            "scenario": cell.scenario.name,
            "setting": cell.setting,
            "seed": cell.seed,
            "run": cell.run,
            "identity": cell.identity(),
        }
        write_text_atomic(d / CELL_FILE, json.dumps(doc, indent=2), hidden=True, error=RunDirError)
    return data


def _write_summary(out: Path, outcomes: list[CellOutcome], reports: list[Path]) -> None:
    doc = {
        "format": "cadelac-benchmark",
        "version": 1,
        "cadelac_version": __version__,
        "reports": [str(r) for r in reports],
        "cells": [
            {
                "label": o.cell.label,
                "scenario": o.cell.scenario.name,
                "setting": o.cell.setting,
                "seed": o.cell.seed,
                "run": o.cell.run,
                "key": o.cell.key,
                "dir": str(cell_dir(out, o.cell)),
                "episodes": o.episodes,
                "status": o.status,
                "seconds": o.seconds,
            }
            for o in outcomes
        ],
    }
    write_text_atomic(out / SUMMARY_FILE, json.dumps(doc, indent=2), hidden=True, error=RunDirError)


def run_benchmark(
    cells: list[Cell],
    out: Path,
    executor: Executor,
    *,
    figures: bool = True,
    on_cell: Callable[[CellOutcome], None] | None = None,
    on_progress: Callable[[CellOutcome, int, int], None] | None = None,
) -> BenchmarkResult:
    """Run every cell not finished yet, then write the comparison report(s).

    Args:
        on_cell: called once a cell is finished (or found finished).
        on_progress: called with (the running cell, its finished episodes, its episodes).

    Raises:
        KeyboardInterrupt: Ctrl-C or SIGTERM; its message says how many cells are kept.
        WorkerDiedError: a worker died more often than the executor retries.
        CadelacError: a cell's evaluation or the report failed on its input.
    """
    start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    outcomes = [CellOutcome(c, episode_count(c)) for c in cells]
    for o in outcomes:
        if is_done(out, o.cell):
            o.status = "cached"
            o.aggregate = json.loads((cell_dir(out, o.cell) / RESULTS_FILE).read_text())[
                "aggregate"
            ]
            if on_cell:
                on_cell(o)
    pending = [o for o in outcomes if o.status != "cached"]
    # Started only when there is work: a fully cached benchmark needs no cluster.
    with executor if pending else contextlib.nullcontext():
        for o in pending:
            t0 = time.perf_counter()

            def progress(done: int, total: int, o: CellOutcome = o) -> None:
                if on_progress:
                    on_progress(o, done, total)

            try:
                data = run_cell(out, o.cell, executor, progress)
            except (KeyboardInterrupt, WorkerDiedError) as exc:
                finished = sum(x.status != "pending" for x in outcomes)
                raise type(exc)(
                    f"{exc} ({finished} of {len(outcomes)} cells finished and kept in "
                    f"{out / 'cells'}: run the same command again to continue)"
                ) from None
            o.status, o.seconds, o.aggregate = "ran", time.perf_counter() - t0, data["aggregate"]
            if on_cell:
                on_cell(o)
    seeds = sorted({o.cell.seed for o in outcomes})
    reports = []
    for seed in seeds:
        dirs = [cell_dir(out, o.cell) for o in outcomes if o.cell.seed == seed]
        target = out / "report" if len(seeds) == 1 else out / "report" / f"seed_{seed}"
        _, report = compare(dirs, target, figures=figures)
        reports.append(report)
    _write_summary(out, outcomes, reports)
    return BenchmarkResult(out, outcomes, reports, time.perf_counter() - start)
