"""``EvalResults`` is the file ``eval_results.json``: what is written reads back equal, keys
beyond the format survive, and a malformed file is refused naming the key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cadelac.errors import CadelacError
from cadelac.results import (
    RESULTS_FILE,
    EpisodeResult,
    EvalResults,
    Timing,
    TimingStats,
    aggregate,
)
from cadelac.results import summary as interval_summary

JOINTS = tuple(f"j{i}" for i in range(1, 8))


def _episode(name: str, ee: float, diverged: bool = False) -> EpisodeResult:
    return EpisodeResult(
        name=name,
        env_id=1,
        traj_id=2,
        payload_mass=1.5,
        samples=100,
        diverged=diverged,
        position_rmse=(ee,) * 7,
        velocity_rmse=(2 * ee,) * 7,
        residual_rmse=(0.5,) * 7,
        residual_rms_actual=(1.0,) * 7,
        ee_rmse=ee,
        fallbacks=1,
    )


def _results(**extra: object) -> EvalResults:
    eps = (_episode("a", 0.01), _episode("b", 0.03, diverged=True))
    stats = TimingStats(1.0, 2.0, 3.0, 1.2, 0)
    return EvalResults(
        controller="nominal",
        scenario="chirp",
        mode="direct",
        robot="panda",
        run_dir=None,
        config={"masses": (0.3, 1.3)},
        joint_names=JOINTS,
        aggregate=aggregate(eps),
        timing=Timing(stats, stats, 20.0),
        solver_status={"Solve_Succeeded": 10},
        wall_seconds=3.5,
        episodes=eps,
        intervals=interval_summary(eps),
        cadelac_version="0.1.0",
        extra=dict(extra),
    )


def test_written_results_read_back_equal(tmp_path: Path) -> None:
    res = _results(deploy={"completed": True, "stop_reason": "done"})
    (tmp_path / RESULTS_FILE).write_text(json.dumps(res.to_json()))
    back = EvalResults.load(tmp_path)
    assert back == res
    assert back.extra["deploy"]["stop_reason"] == "done"
    assert back.directory == tmp_path
    assert back.aggregate.diverged == 1 and back.aggregate.diverged_fraction == 0.5
    assert back.aggregate.ee_rmse == pytest.approx(0.02)
    assert back.episodes[1].metric("velocity_rmse") == (0.06,) * 7
    with pytest.raises(KeyError, match="unknown episode metric"):
        back.episodes[0].metric("speed")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["aggregate"].update(ee_rmse=float("nan")), "'aggregate.ee_rmse' is NaN"),
        (lambda d: d["episodes"][1].update(diverged=1), "'episodes[1].diverged' must be true"),
        (lambda d: d["aggregate"].update(diverged=3), "'aggregate.diverged' must be <= "),
        (lambda d: d["timing_ms"]["model"].pop("p99"), "missing key 'timing_ms.model.p99'"),
        (lambda d: d.update(controller="../x"), "'controller' must be a name"),
        (lambda d: d.update(version=2), "newer than supported"),
        (lambda d: d["episodes"][0]["position_rmse"].pop(), "a list of 7 numbers"),
    ],
)
def test_malformed_results_are_refused_naming_the_key(edit, message: str) -> None:  # type: ignore[no-untyped-def]
    doc = _results().to_json()
    edit(doc)
    with pytest.raises(CadelacError, match=message.replace("[", r"\[").replace("]", r"\]")):
        EvalResults.from_json(doc, "f.json")
