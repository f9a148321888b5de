"""Closed-loop results shared by ``cadelac eval`` and ``cadelac deploy``: the metrics of an
episode, their aggregates over episodes, timing statistics and the results file's name
(both write the same ``eval_results.json`` format, documented in ``docs/eval_results.md``).
"""

from cadelac.results.metrics import aggregate, episode_metrics, timing_stats

RESULTS_FILE = "eval_results.json"
"""The results file of an evaluation or a deploy (its presence marks a complete one)."""

RESULTS_FORMAT = "cadelac-eval-results"
"""The ``format`` key of that file."""

__all__ = ["RESULTS_FILE", "RESULTS_FORMAT", "aggregate", "episode_metrics", "timing_stats"]
