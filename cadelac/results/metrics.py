"""Tracking, residual-prediction and timing metrics of closed-loop episodes.

Per episode and joint ``j``: ``RMSE_j = sqrt(mean_t (x_j(t) - x_ref_j(t))²)`` for positions
[rad] and velocities [rad/s]; the residual-torque prediction error
``sqrt(mean_t (tau_pred_j - (tau - tau_nom)_j)²)`` [N·m]; the end-effector error
``sqrt(mean_t ||p_ee - p_ee_ref||²)`` [m] with ``p_ee_ref = FK(q_ref)``. Aggregates are means
over episodes (as the paper's tables). Timing percentiles are over all control steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cadelac.io import EpisodeRecord


def _rmse(err: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(err), axis=0))


def episode_metrics(record: EpisodeRecord, diverged: bool) -> dict[str, Any]:
    ex = record.extra_arrays
    return {
        "name": record.name,
        "env_id": record.env_id,
        "traj_id": record.traj_id,
        "payload_mass": record.payload_mass,
        "samples": record.num_samples,
        "diverged": bool(diverged),
        "position_rmse": _rmse(record.q - record.q_ref).tolist(),
        "velocity_rmse": _rmse(record.qd - record.qd_ref).tolist(),
        "residual_rmse": _rmse(np.asarray(ex["tau_pred"]) - record.tau_res).tolist(),
        "residual_rms_actual": _rmse(record.tau_res).tolist(),
        "ee_rmse": float(
            np.sqrt(np.mean(np.sum(np.square(np.asarray(ex["ee_pos"]) - ex["ee_ref"]), axis=1)))
        ),
        "fallbacks": int(record.extra_attrs.get("fallbacks", 0)),  # type: ignore[call-overload]
    }


def timing_stats(ms: np.ndarray, deadline_ms: float) -> dict[str, float | int]:
    ms = np.asarray(ms, dtype=float)
    if ms.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "mean": float("nan")}
    return {
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
        "mean": float(ms.mean()),
        "deadline_misses": int(np.sum(ms > deadline_ms)),
    }


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over episodes (diverged ones included, and counted)."""

    def mean_of(key: str) -> list[float]:
        return np.mean([e[key] for e in episodes], axis=0).tolist()

    return {
        "episodes": len(episodes),
        "diverged": int(sum(e["diverged"] for e in episodes)),
        "fallbacks": int(sum(e["fallbacks"] for e in episodes)),
        "position_rmse": mean_of("position_rmse"),
        "velocity_rmse": mean_of("velocity_rmse"),
        "residual_rmse": mean_of("residual_rmse"),
        "residual_rms_actual": mean_of("residual_rms_actual"),
        "ee_rmse": float(np.mean([e["ee_rmse"] for e in episodes])),
    }
