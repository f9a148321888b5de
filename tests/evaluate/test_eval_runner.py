"""``evaluate``: the files it writes, their documented keys, and parallel == serial."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cadelac.errors import ConfigError, RunDirError
from cadelac.evaluate import EvalConfig, ScenarioConfig, evaluate
from cadelac.io import open_dataset
from cadelac.results import RESULTS_FILE, EvalResults

DOC = Path(__file__).resolve().parents[2] / "docs" / "eval_results.md"
SMALL = ScenarioConfig(envs=2, trajs=2, seed=3, duration=0.6)


def documented_keys() -> tuple[list[str], list[str], list[str]]:
    """Dotted result keys, per-episode keys and extra arrays listed in docs/eval_results.md."""
    text = DOC.read_text()
    keys: list[str] = []
    episode_keys: list[str] = []
    for line in text.splitlines():
        if not line.startswith("| `"):
            continue
        first, meaning = line.split("|")[1], line.split("|")[3]
        names = re.findall(r"`([^`]+)`", first)
        head = names[0]
        for n in names:
            keys.append(head.rsplit(".", 1)[0] + n if n.startswith(".") else n)
        if head == "episodes":
            episode_keys = re.findall(r"`([^`]+)`", meaning)
    extra = text.split("Extra arrays of each episode")[1]
    # Names outside parentheses (those inside only refer to other things).
    listed = re.sub(r"\([^()]*\)", "", extra.split("Attributes")[0])
    arrays = re.findall(r"`([a-z_]+)`", listed)
    return keys, episode_keys, arrays


def dig(obj: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        assert part in obj, f"{dotted!r} documented but missing"
        obj = obj[part]
    return obj


@pytest.fixture(scope="module")
def lqr_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval") / "lqr"
    evaluate(EvalConfig(controller="lqr", scenario_config=SMALL), out)
    return out


def test_writes_results_csv_and_log(lqr_out: Path) -> None:
    for name in (RESULTS_FILE, "metrics.csv", "episodes.h5"):
        assert (lqr_out / name).is_file()
    assert not [p.name for p in lqr_out.iterdir() if ".tmp" in p.name]


def test_results_hold_every_documented_key(lqr_out: Path) -> None:
    res = json.loads((lqr_out / RESULTS_FILE).read_text())
    keys, episode_keys, _ = documented_keys()
    assert len(keys) > 20 and "timing_ms.deadline_ms" in keys and "aggregate.fallbacks" in keys
    for k in keys:
        dig(res, k)
    assert res["format"] == "cadelac-eval-results" and res["version"] == 1
    assert res["controller"] == "lqr" and res["scenario"] == "chirp" and res["mode"] == "direct"
    assert res["timing_ms"]["deadline_ms"] == pytest.approx(20.0)
    for stats in (res["timing_ms"]["total"], res["timing_ms"]["model"]):
        assert {"p50", "p99", "max", "mean", "deadline_misses"} <= set(stats)
        assert 0 < stats["p50"] <= stats["p99"] <= stats["max"]
    assert len(res["episodes"]) == 4 and res["aggregate"]["episodes"] == 4
    for ep in res["episodes"]:
        assert set(episode_keys) <= set(ep)
        assert ep["samples"] == 30
    assert sum(res["solver_status"].values()) == 4 * 30
    assert len(res["joint_names"]) == 7
    # The aggregate is the mean over episodes.
    np.testing.assert_allclose(
        res["aggregate"]["position_rmse"],
        np.mean([e["position_rmse"] for e in res["episodes"]], axis=0),
    )


def test_log_opens_as_eval_dataset_and_matches_results(lqr_out: Path) -> None:
    res = json.loads((lqr_out / RESULTS_FILE).read_text())
    _, _, arrays = documented_keys()
    with open_dataset(lqr_out / "episodes.h5") as ds:
        assert ds.attrs.kind == "eval-log"
        assert ds.attrs.seed == 3
        assert list(ds.episode_names) == [e["name"] for e in res["episodes"]]
        for meta in res["episodes"]:
            ep = ds.episode(meta["name"])
            assert set(arrays) <= set(ep.extra_arrays)
            assert ep.extra_attrs["policy"] == "lqr"
            rmse = np.sqrt(np.mean((ep.q - ep.q_ref) ** 2, axis=0))
            np.testing.assert_allclose(rmse, meta["position_rmse"], rtol=1e-4, atol=1e-7)
            assert ep.payload_mass == pytest.approx(meta["payload_mass"], rel=1e-6)


def test_metrics_csv_has_a_row_per_episode_and_joint(lqr_out: Path) -> None:
    res = json.loads((lqr_out / RESULTS_FILE).read_text())
    with (lqr_out / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 7
    by = {(r["episode"], r["joint"]): r for r in rows}
    for ep in res["episodes"]:
        for j, name in enumerate(res["joint_names"]):
            r = by[(ep["name"], name)]
            assert float(r["position_rmse"]) == pytest.approx(ep["position_rmse"][j])
            assert float(r["ee_rmse"]) == pytest.approx(ep["ee_rmse"])


def test_refuses_existing_results_without_force(lqr_out: Path) -> None:
    before = (lqr_out / RESULTS_FILE).read_text()
    with pytest.raises(RunDirError, match="--force"):
        evaluate(EvalConfig(controller="lqr", scenario_config=SMALL), lqr_out)
    assert (lqr_out / RESULTS_FILE).read_text() == before


def test_force_overwrites(tmp_path: Path) -> None:
    cfg = EvalConfig(
        controller="lqr", scenario_config=ScenarioConfig(envs=1, trajs=1, duration=0.2)
    )
    evaluate(cfg, tmp_path)
    out = evaluate(cfg, tmp_path, force=True)
    assert json.loads((tmp_path / RESULTS_FILE).read_text())["wall_seconds"] == pytest.approx(
        out.results.wall_seconds
    )


def test_two_workers_give_the_same_metrics(lqr_out: Path, tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    out = evaluate(
        EvalConfig(controller="lqr", scenario_config=SMALL),
        tmp_path,
        workers=2,
        on_progress=lambda d, n: seen.append((d, n)),
    )
    serial = json.loads((lqr_out / RESULTS_FILE).read_text())
    assert seen[-1] == (4, 4)
    assert [e.name for e in out.results.episodes] == [e["name"] for e in serial["episodes"]]
    for a, b in zip(out.results.episodes, serial["episodes"], strict=True):
        for key in ("position_rmse", "velocity_rmse", "residual_rmse", "ee_rmse"):
            np.testing.assert_allclose(a.metric(key), b[key], rtol=1e-12, atol=0)
    for key in ("position_rmse", "residual_rmse", "ee_rmse", "diverged"):
        np.testing.assert_allclose(getattr(out.results.aggregate, key), serial["aggregate"][key])
    # The typed results are the file's contents, read back identically.
    assert EvalResults.load(tmp_path) == out.results


def test_swing_scenario_runs_with_its_pendulum(tmp_path: Path) -> None:
    cfg = EvalConfig(
        controller="lqr", scenario="swing", scenario_config=ScenarioConfig(duration=1.0)
    )
    res = evaluate(cfg, tmp_path).results
    assert res.aggregate.episodes == 1 and res.aggregate.diverged == 0
    assert res.episodes[0].payload_mass == 2.0
    with open_dataset(tmp_path / "episodes.h5") as ds:
        ep = ds.episode(ds.episode_names[0])
        assert ep.extra_arrays["pendulum_angle"].shape == (50, 2)
        assert np.abs(ep.extra_arrays["pendulum_angle"]).max() > 0.05


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"controller": "pid"}, "unknown controller 'pid'"),
        ({"controller": "lqr", "scenario": "spiral"}, "unknown scenario 'spiral'"),
        ({"controller": "lqr", "mode": "hybrid"}, "mode must be"),
        ({"controller": "lqr", "horizon": 0}, "horizon"),
        ({"controller": "cadelac"}, "needs --run"),
    ],
)
def test_config_is_validated_before_any_work(
    kwargs: dict[str, Any], match: str, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match=match):
        evaluate(EvalConfig(**kwargs), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_workers_must_be_positive(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="workers"):
        evaluate(EvalConfig(controller="lqr"), tmp_path, workers=0)
