"""compare on one common episode: its values, no interval, nobody marked best (a zero-width
interval would "separate" any two controllers)."""

from __future__ import annotations

from cadelac.compare import build_tables
from cadelac.results import EpisodeResult, EvalResults, Timing, TimingStats, aggregate
from cadelac.results import summary as interval_summary


def _result(controller: str, ee: float, names: tuple[str, ...] = ("e0",)) -> EvalResults:
    eps = tuple(
        EpisodeResult(
            name=n,
            env_id=0,
            traj_id=i,
            payload_mass=2.3,
            samples=100,
            diverged=False,
            position_rmse=(ee,) * 7,
            velocity_rmse=(ee,) * 7,
            residual_rmse=(ee,) * 7,
            residual_rms_actual=(1.0,) * 7,
            ee_rmse=ee * (1.0 + 0.1 * i),
        )
        for i, n in enumerate(names)
    )
    t = TimingStats(1.0, 2.0, 3.0, 1.0, 0)
    return EvalResults(
        controller=controller,
        scenario="lemniscate",
        mode="robot",
        robot="fr3",
        run_dir=None,
        config={},
        joint_names=tuple(f"j{i}" for i in range(7)),
        aggregate=aggregate(eps),
        timing=Timing(t, t, 20.0),
        solver_status={},
        wall_seconds=1.0,
        episodes=eps,
        intervals=interval_summary(eps),
    )


def test_one_common_episode_has_no_interval_and_no_best() -> None:
    tabs = {
        t.title: t
        for t in build_tables([_result("nominal", 0.2), _result("a", 0.05)])["lemniscate (robot)"]
    }
    for title in ("position tracking RMSE", "end-effector RMSE and reduction vs nominal MPC"):
        t = tabs[title]
        assert not t.low and not t.high
        assert t.best() == [None] * len(t.columns)
        assert "no interval, nothing marked best" in t.note
    assert tabs["end-effector RMSE and reduction vs nominal MPC"].rows["a"][0] == 50.0


def test_two_common_episodes_keep_intervals_and_marks() -> None:
    two = ("e0", "e1")
    tabs = {
        t.title: t
        for t in build_tables([_result("nominal", 0.2, two), _result("a", 0.05, two)])[
            "lemniscate (robot)"
        ]
    }
    ee = tabs["end-effector RMSE and reduction vs nominal MPC"]
    assert ee.has_interval("a") and ee.best()[0] == "a"
