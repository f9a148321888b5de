"""Statistics over episodes: bootstrap intervals with known answers, paired reductions, and
the common subset that no diverged episode enters."""

from __future__ import annotations

import numpy as np
import pytest

from cadelac.results import EpisodeResult
from cadelac.results.statistics import (
    bootstrap_mean,
    common_subset,
    divergence_rate,
    intervals,
    paired_reduction,
    select,
)


def test_bootstrap_interval_matches_the_normal_theory_of_a_mean() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, 400)
    ci = bootstrap_mean(x, resamples=4000, seed=1)
    assert float(ci.value) == pytest.approx(x.mean())
    half = 1.96 * x.std(ddof=1) / np.sqrt(x.size)  # the normal-theory 95 % half-width
    assert float(ci.high - ci.low) == pytest.approx(2 * half, rel=0.1)
    assert ci.low < ci.value < ci.high


def test_bootstrap_is_seeded_per_joint_and_exact_for_constant_data() -> None:
    x = np.array([[1.0, 5.0], [2.0, 5.0], [3.0, 5.0], [4.0, 5.0]])
    a, b = bootstrap_mean(x, seed=3), bootstrap_mean(x, seed=3)
    np.testing.assert_array_equal(a.low, b.low)
    np.testing.assert_allclose(a.value, [2.5, 5.0])
    assert a.low[1] == a.high[1] == 5.0  # a constant joint has no spread
    assert 1.0 <= a.low[0] < 2.5 < a.high[0] <= 4.0
    one = bootstrap_mean([[0.7, 0.2]])
    np.testing.assert_array_equal(one.low, one.high)


def test_paired_reduction_of_a_proportional_controller_is_exact() -> None:
    base = np.random.default_rng(0).uniform(0.1, 1.0, (50, 7))
    r = paired_reduction(0.4 * base, base)
    np.testing.assert_allclose(r.value, 0.6)
    # Every paired resample gives the same ratio, so the interval has no width.
    np.testing.assert_allclose(r.low, 0.6)
    np.testing.assert_allclose(r.high, 0.6)


def test_pairing_removes_the_shared_episode_difficulty() -> None:
    rng = np.random.default_rng(1)
    difficulty = rng.lognormal(0.0, 1.0, 200)
    base = difficulty * rng.uniform(0.95, 1.05, 200)
    ours = 0.5 * difficulty * rng.uniform(0.95, 1.05, 200)
    paired = paired_reduction(ours, base)
    # Unpaired: each mean's own interval is wide because episodes differ a lot.
    lo_a, hi_a = bootstrap_mean(ours).low, bootstrap_mean(ours).high
    assert float(paired.high - paired.low) < 0.1 * float((hi_a - lo_a) / np.mean(ours))
    assert paired.low < 0.5 < paired.high


def _ep(name: str, ee: float = 0.1, div: bool = False) -> EpisodeResult:
    return EpisodeResult(
        name=name,
        env_id=0,
        traj_id=0,
        payload_mass=1.0,
        samples=10,
        diverged=div,
        position_rmse=(ee,) * 7,
        velocity_rmse=(ee,) * 7,
        residual_rmse=(ee,) * 7,
        residual_rms_actual=(1.0,) * 7,
        ee_rmse=ee,
    )


def test_a_diverged_episode_never_enters_the_common_subset() -> None:
    def ep(name: str, div: bool) -> EpisodeResult:
        return _ep(name, div=div)

    runs = {
        "nominal": [ep("a", False), ep("b", True), ep("c", False), ep("d", False)],
        "cadelac": [ep("a", False), ep("b", False), ep("c", True), ep("d", False)],
        "ekf": [ep("a", False), ep("b", False), ep("d", False)],  # did not run c
    }
    assert common_subset(runs) == ["a", "d"]
    assert divergence_rate(runs["nominal"]) == (1, 4, 0.25)
    assert [e.name for e in select(runs["ekf"], ["d", "a"])] == ["d", "a"]
    with pytest.raises(KeyError):
        select(runs["ekf"], ["c"])


def test_intervals_of_episodes_and_separation() -> None:
    rng = np.random.default_rng(2)
    good = [_ep(f"g{i}", v) for i, v in enumerate(rng.normal(0.03, 0.003, 100))]
    bad = [_ep(f"b{i}", v) for i, v in enumerate(rng.normal(0.15, 0.01, 100))]
    a = intervals(good, metrics=("ee_rmse",))["ee_rmse"]
    b = intervals(bad, metrics=("ee_rmse",))["ee_rmse"]
    assert bool(a.separates_below(b)) and not bool(b.separates_below(a))
    assert set(a.to_dict()) == {"value", "low", "high"}


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: bootstrap_mean([]), "no episodes"),
        (lambda: bootstrap_mean([1.0, np.nan]), "non-finite"),
        (lambda: bootstrap_mean([1.0], level=1.0), "level"),
        (lambda: paired_reduction([1.0, 2.0], [1.0]), "must match"),
        (lambda: paired_reduction([1.0], [0.0]), "zero"),
    ],
)
def test_bad_inputs_are_refused(call, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=message):
        call()


def test_summary_has_all_and_finished_episodes() -> None:
    from cadelac.results import aggregate, summary

    ep = _ep
    eps = [ep("a", 0.1, False), ep("b", 0.3, False), ep("c", 5.0, True)]
    s = summary(eps)
    assert s["all"]["ee_rmse"]["value"] == pytest.approx(aggregate(eps).ee_rmse)
    assert s["finished"]["episodes"] == 2
    assert s["finished"]["ee_rmse"]["value"] == pytest.approx(0.2)
    assert s["finished"]["ee_rmse"]["high"] <= 0.3  # the diverged episode is not in it
    assert summary([ep("x", 1.0, True)])["finished"] is None
