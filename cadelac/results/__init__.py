"""Closed-loop results shared by ``cadelac eval`` and ``cadelac deploy``: the metrics of an
episode, their aggregates over episodes with bootstrap intervals and the statistics that
keep diverged episodes out of comparisons, timing statistics and the results file's name
(both write the same ``eval_results.json`` format, documented in ``docs/eval_results.md``).
"""

from cadelac.results.metrics import aggregate, episode_metrics, timing_stats
from cadelac.results.statistics import summary

RESULTS_FILE = "eval_results.json"
"""The results file of an evaluation or a deploy (its presence marks a complete one)."""

RESULTS_FORMAT = "cadelac-eval-results"
"""The ``format`` key of that file."""

__all__ = [
    "RESULTS_FILE",
    "RESULTS_FORMAT",
    "aggregate",
    "episode_metrics",
    "summary",
    "timing_stats",
]
