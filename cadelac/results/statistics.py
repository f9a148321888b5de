"""Statistics over closed-loop episodes that survive divergence: common subsets, bootstrap
intervals, paired reductions.

An episode metric (an RMSE per joint, the end-effector RMSE) is one number per episode, so a
controller's aggregate is the mean over its episodes and its uncertainty comes from which
episodes were drawn. The 95 % interval is the percentile bootstrap over episodes: ``B``
resamples of the episodes with replacement (seeded, so a report is reproducible), the mean of
each, and the 2.5 / 97.5 % quantiles of those means.

Comparing controllers is only fair on the same episodes, and only on episodes that all of them
finished: a diverged episode's RMSE measures a blow-up, not tracking. :func:`common_subset` gives
the episodes (by name) that every compared controller ran without diverging; aggregates are
reported on it, and the all-episodes figure beside it.

A reduction of controller ``a`` against a baseline ``b`` on common episodes ``i`` is

    r = 1 - mean_i a_i / mean_i b_i                                          [-, x 100 = %]

(the paper's "RMSE reduction"). Its interval is the *paired* bootstrap: the same resampled
episodes for both, which keeps the episode-to-episode difficulty shared by both controllers out
of the interval.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadelac.results.schema import METRICS, EpisodeResult

DEFAULT_RESAMPLES = 2000
DEFAULT_LEVEL = 0.95
DEFAULT_SEED = 0


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap interval; arrays for per-joint metrics."""

    value: np.ndarray
    low: np.ndarray
    high: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        def plain(x: np.ndarray) -> float | list[float]:
            return float(x) if x.ndim == 0 else x.tolist()

        return {"value": plain(self.value), "low": plain(self.low), "high": plain(self.high)}

    def separates_below(self, other: Interval) -> np.ndarray:
        """Where this interval lies wholly below ``other``'s (a clearly smaller error)."""
        return np.asarray(self.high < other.low)


def _resample_indices(n: int, resamples: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, n, size=(resamples, n))


def _check_level(level: float) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"interval level must lie in (0, 1), got {level}")


def bootstrap_mean(
    values: np.ndarray | Sequence[Any],
    *,
    resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
) -> Interval:
    """Mean over episodes (axis 0) of ``values`` (n, ...) and its percentile-bootstrap interval.

    One episode gives a zero-width interval (there is nothing to resample).

    Raises:
        ValueError: no episodes, a non-finite value, or a level outside (0, 1).
    """
    _check_level(level)
    x = np.asarray(values, dtype=float)
    if x.shape[0] == 0:
        raise ValueError("no episodes to aggregate")
    if not np.all(np.isfinite(x)):
        raise ValueError("a non-finite episode metric cannot be aggregated")
    mean = x.mean(axis=0)
    idx = _resample_indices(x.shape[0], resamples, seed)
    means = x[idx].mean(axis=1)  # (B, ...)
    alpha = 0.5 * (1.0 - level)
    low, high = np.quantile(means, [alpha, 1.0 - alpha], axis=0)
    return Interval(mean, np.minimum(low, mean), np.maximum(high, mean))


def paired_reduction(
    controller: np.ndarray | Sequence[Any],
    baseline: np.ndarray | Sequence[Any],
    *,
    resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
) -> Interval:
    """``1 - mean(controller) / mean(baseline)`` over paired episodes (axis 0, same order) and
    its paired-bootstrap interval [-]; multiply by 100 for percent.

    Raises:
        ValueError: different episode counts, no episodes, non-finite values, or a baseline
            mean of zero.
    """
    _check_level(level)
    a = np.asarray(controller, dtype=float)
    b = np.asarray(baseline, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"paired episodes must match: {a.shape} against {b.shape}")
    if a.shape[0] == 0:
        raise ValueError("no episodes to compare")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("a non-finite episode metric cannot be compared")
    if np.any(b.mean(axis=0) <= 0.0):
        raise ValueError("the baseline's mean error is zero: no reduction is defined")
    value = 1.0 - a.mean(axis=0) / b.mean(axis=0)
    idx = _resample_indices(a.shape[0], resamples, seed)
    denom = b[idx].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        reductions = 1.0 - a[idx].mean(axis=1) / denom
    reductions = np.where(denom > 0.0, reductions, np.nan)
    alpha = 0.5 * (1.0 - level)
    low, high = np.nanquantile(reductions, [alpha, 1.0 - alpha], axis=0)
    return Interval(value, np.minimum(low, value), np.maximum(high, value))


def divergence_rate(episodes: Sequence[EpisodeResult]) -> tuple[int, int, float]:
    """``(diverged, total, fraction)`` of a controller's episodes."""
    total = len(episodes)
    diverged = sum(e.diverged for e in episodes)
    return diverged, total, (diverged / total if total else float("nan"))


def common_subset(by_controller: Mapping[str, Sequence[EpisodeResult]]) -> list[str]:
    """Names of the episodes that every controller ran and none diverged, sorted.

    A controller that did not run an episode excludes it too: comparing on different episodes
    would compare their difficulty, not the controllers.
    """
    names: set[str] | None = None
    for episodes in by_controller.values():
        finished = {e.name for e in episodes if not e.diverged}
        names = finished if names is None else names & finished
    return sorted(names or ())


def select(episodes: Sequence[EpisodeResult], names: Sequence[str]) -> list[EpisodeResult]:
    """The episodes named ``names``, in that order.

    Raises:
        KeyError: a name the controller did not run.
    """
    by_name = {e.name: e for e in episodes}
    return [by_name[n] for n in names]


def intervals(
    episodes: Sequence[EpisodeResult],
    *,
    metrics: Sequence[str] = METRICS,
    resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
) -> dict[str, Interval]:
    """:func:`bootstrap_mean` of every metric in ``metrics`` over ``episodes`` (one shared
    resampling seed, so the metrics' intervals come from the same resamples)."""
    return {
        key: bootstrap_mean(
            [e.metric(key) for e in episodes], resamples=resamples, level=level, seed=seed
        )
        for key in metrics
    }


def summary(
    episodes: Sequence[EpisodeResult],
    *,
    resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
) -> dict[str, Any]:
    """The ``intervals`` entry of ``eval_results.json``: bootstrap intervals of every metric
    of :data:`~cadelac.results.schema.METRICS` over all episodes (``all``, the figure
    ``aggregate`` gives) and over the episodes that did not diverge (``finished``, with their
    count; ``None`` when every episode diverged), as plain data (``{"value", "low",
    "high"}`` per metric)."""
    finished = [e for e in episodes if not e.diverged]

    def plain(eps: Sequence[EpisodeResult]) -> dict[str, Any]:
        found = intervals(eps, resamples=resamples, level=level, seed=seed)
        return {k: v.to_dict() for k, v in found.items()}

    return {
        "level": level,
        "resamples": resamples,
        "seed": seed,
        "all": plain(episodes) if episodes else None,
        "finished": {"episodes": len(finished), **plain(finished)} if finished else None,
    }
