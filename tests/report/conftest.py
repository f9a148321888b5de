"""Small real ``cadelac eval`` outputs the report tests render and compare."""

from __future__ import annotations

from pathlib import Path

import pytest

from cadelac.evaluate import EvalConfig, ScenarioConfig, evaluate


@pytest.fixture(scope="session")
def pick_place_evals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """nominal and lqr on the first 6 s of pick-place (its first pick at 5 s), direct mode."""
    root = tmp_path_factory.mktemp("report_evals")
    short = ScenarioConfig(duration=6.0)
    out = {}
    for c in ("nominal", "lqr"):
        out[c] = root / c
        evaluate(EvalConfig(controller=c, scenario="pick-place", scenario_config=short), out[c])
    return out
