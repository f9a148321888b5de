"""Closed-loop results shared by ``cadelac eval`` and ``cadelac deploy``: the metrics of an
episode, their aggregates over episodes with bootstrap intervals and the statistics that
keep diverged episodes out of comparisons, timing statistics and the results file's name
(both write the same ``eval_results.json`` format, documented in ``docs/eval_results.md``,
as the typed :class:`EvalResults` of :mod:`cadelac.results.schema`).
"""

from cadelac.results.metrics import aggregate, episode_metrics, timing_stats
from cadelac.results.schema import (
    RESULTS_FILE,
    RESULTS_FORMAT,
    RESULTS_VERSION,
    Aggregate,
    EpisodeResult,
    EvalResults,
    Timing,
    TimingStats,
)
from cadelac.results.statistics import summary

__all__ = [
    "RESULTS_FILE",
    "RESULTS_FORMAT",
    "RESULTS_VERSION",
    "Aggregate",
    "EpisodeResult",
    "EvalResults",
    "Timing",
    "TimingStats",
    "aggregate",
    "episode_metrics",
    "summary",
    "timing_stats",
]
