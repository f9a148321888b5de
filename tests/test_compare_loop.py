"""compare's deploy loop real-time table (only when every result is a deploy)."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

from cadelac.compare import _loop_table


def _loop(results: dict[str, dict[str, Any]]) -> Any:
    """``_loop_table`` of results holding only these extra keys (all it reads)."""
    return _loop_table({c: SimpleNamespace(extra=e) for c, e in results.items()})  # type: ignore[misc]


def _timing(missed: int, age_p99: float) -> dict:
    return {
        "cycles": 6000,
        "missed_cycles": missed,
        "late_cycles": 2 * missed,
        "jitter_ms": {"std": 0.1, "p99_abs_dev": 0.4, "max_abs_dev": 3.0},
        "feedforward_age_ms": {"p50": 10.0, "p99": age_p99, "max": 40.0},
        "faded_cycles": 0,
    }


def test_loop_table_reads_each_deploys_timing() -> None:
    t = _loop(
        {
            "nominal": {"deploy": {"timing": _timing(3, 20.0)}},
            "cadelac": {"deploy": {"timing": _timing(0, 25.0)}},
        }
    )
    assert t is not None
    assert t.columns[:3] == ["cycles", "missed", "late"]
    assert t.rows["nominal"][1:3] == [3.0, 6.0]
    assert t.rows["cadelac"][t.columns.index("ff age p99 [ms]")] == 25.0
    assert t.best() == [None] * len(t.columns)  # figures, not a ranking


def test_loop_table_needs_every_result_to_be_a_deploy() -> None:
    assert _loop({"nominal": {"deploy": {"timing": _timing(0, 1.0)}}, "ekf": {}}) is None
    part = _timing(0, 1.0)
    del part["jitter_ms"]
    t = _loop({"nominal": {"deploy": {"timing": part}}})
    assert t is not None and math.isnan(t.rows["nominal"][3])
