"""``cadelac benchmark``: the paper's whole evaluation from one YAML spec, as one resumable
command (:mod:`cadelac.benchmark.spec` the spec, :mod:`cadelac.benchmark.cells` its cells
and their cache keys, :mod:`cadelac.benchmark.runner` the run and the report)."""

from cadelac.benchmark.cells import Cell, expand
from cadelac.benchmark.runner import (
    BenchmarkResult,
    CellOutcome,
    episode_count,
    is_done,
    run_benchmark,
)
from cadelac.benchmark.spec import BenchmarkSpec, load_spec, parse_spec

__all__ = [
    "BenchmarkResult",
    "BenchmarkSpec",
    "Cell",
    "CellOutcome",
    "episode_count",
    "expand",
    "is_done",
    "load_spec",
    "parse_spec",
    "run_benchmark",
]
