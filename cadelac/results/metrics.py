"""Tracking, residual-prediction and timing metrics of closed-loop episodes.

Per episode and joint ``j``: ``RMSE_j = sqrt(mean_t (x_j(t) - x_ref_j(t))²)`` for positions
[rad] and velocities [rad/s]; the residual-torque prediction error
``sqrt(mean_t (tau_pred_j - (tau - tau_nom)_j)²)`` [N·m]; the end-effector error
``sqrt(mean_t ||p_ee - p_ee_ref||²)`` [m] with ``p_ee_ref = FK(q_ref)``. Aggregates are means
over episodes (as the paper's tables). Timing percentiles are over all control steps.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cadelac.io import EpisodeRecord
from cadelac.results.schema import JOINT_METRICS, Aggregate, EpisodeResult, TimingStats


def _rmse(err: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(err), axis=0))


def _per_joint(x: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in x)


def episode_metrics(record: EpisodeRecord, diverged: bool) -> EpisodeResult:
    """The metrics of one logged episode (its ``extra_arrays`` hold ``tau_pred``, ``ee_pos``
    and ``ee_ref``)."""
    ex = record.extra_arrays
    return EpisodeResult(
        name=record.name,
        env_id=int(record.env_id),
        traj_id=int(record.traj_id),
        payload_mass=float(record.payload_mass),
        samples=int(record.num_samples),
        diverged=bool(diverged),
        position_rmse=_per_joint(_rmse(record.q - record.q_ref)),
        velocity_rmse=_per_joint(_rmse(record.qd - record.qd_ref)),
        residual_rmse=_per_joint(_rmse(np.asarray(ex["tau_pred"]) - record.tau_res)),
        residual_rms_actual=_per_joint(_rmse(record.tau_res)),
        ee_rmse=float(
            np.sqrt(np.mean(np.sum(np.square(np.asarray(ex["ee_pos"]) - ex["ee_ref"]), axis=1)))
        ),
        fallbacks=int(record.extra_attrs.get("fallbacks", 0)),  # type: ignore[call-overload]
    )


def timing_stats(ms: np.ndarray, deadline_ms: float) -> TimingStats:
    """Percentiles of per-step times ``ms`` [ms]; all NaN when nothing was timed."""
    ms = np.asarray(ms, dtype=float)
    if ms.size == 0:
        nan = float("nan")
        return TimingStats(nan, nan, nan, nan, 0)
    return TimingStats(
        p50=float(np.percentile(ms, 50)),
        p99=float(np.percentile(ms, 99)),
        max=float(ms.max()),
        mean=float(ms.mean()),
        deadline_misses=int(np.sum(ms > deadline_ms)),
    )


def aggregate(episodes: Sequence[EpisodeResult]) -> Aggregate:
    """Means over episodes (diverged ones included, and counted)."""

    def mean_of(key: str) -> tuple[float, ...]:
        return _per_joint(np.mean([getattr(e, key) for e in episodes], axis=0))

    m = {key: mean_of(key) for key in JOINT_METRICS}
    return Aggregate(
        episodes=len(episodes),
        diverged=int(sum(e.diverged for e in episodes)),
        fallbacks=int(sum(e.fallbacks for e in episodes)),
        position_rmse=m["position_rmse"],
        velocity_rmse=m["velocity_rmse"],
        residual_rmse=m["residual_rmse"],
        residual_rms_actual=m["residual_rms_actual"],
        ee_rmse=float(np.mean([e.ee_rmse for e in episodes])),
    )
