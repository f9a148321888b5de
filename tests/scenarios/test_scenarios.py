"""Evaluation scenarios: what is tracked, and which payload is attached when.

* chirp: payloads inside the configured box, a pure function of the seed, and never the
  training draws for an equal integer seed (distinct ``SeedSequence`` spawn keys);
* lemniscate: the FK of ``q_ref`` is paper eq. 9 (after the 1 s ramp), position-only IK
  leaves joint 7 still, and ``qd_ref``/``qdd_ref`` are the derivatives of ``q_ref``;
* pick-place: 26 s, payload 3, 0, 2, 0 kg at 5.0, 11.5, 18.0, 24.5 s, the reference at rest
  during the four 3 s waits, at the documented poses, inside the joint limits;
* swing: the lemniscate with a 2 kg weight on the passive pendulum.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cadelac import scenarios as scn
from cadelac.collect.config import CollectConfig
from cadelac.collect.runner import env_payload, episode_seed
from cadelac.errors import ConfigError
from cadelac.evaluate.runner import EvalConfig
from cadelac.robot import NO_PAYLOAD, NominalModel, Payload, RobotSpec
from cadelac.scenarios import ScenarioConfig, available_scenarios, make_episodes
from cadelac.scenarios import chirp as chirp_module
from cadelac.scenarios import lemniscate as lemniscate_module
from cadelac.scenarios import pick_place as pick_place_module
from cadelac.sim.pendulum import PendulumPayload
from cadelac.trajectories.excitation import ExcitationConfig

LEMNISCATE_CONFIG = ScenarioConfig(duration=3.0)


def fd_check(ref: scn.Reference, t: np.ndarray, h: float = 1e-5) -> tuple[float, float]:
    """Largest error of qd_ref and qdd_ref against central differences of the reference."""
    q_p, qd_p, _ = ref.evaluate(t + h)
    q_m, qd_m, _ = ref.evaluate(t - h)
    _, qd, qdd = ref.evaluate(t)
    err_v = np.abs((q_p - q_m) / (2 * h) - qd).max() / max(np.abs(qd).max(), 1.0)
    err_a = np.abs((qd_p - qd_m) / (2 * h) - qdd).max() / max(np.abs(qdd).max(), 1.0)
    return float(err_v), float(err_a)


# --- registry -----------------------------------------------------------------------------
def test_registry_lists_every_scenario() -> None:
    assert {"chirp", "lemniscate", "pick-place", "swing"} <= set(available_scenarios())


def test_unknown_scenario_is_a_config_error(panda_spec: RobotSpec) -> None:
    with pytest.raises(ConfigError, match="unknown scenario 'figure-nine'"):
        make_episodes("figure-nine", panda_spec, ScenarioConfig())
    with pytest.raises(ConfigError, match="unknown scenario"):
        EvalConfig(controller="lqr", scenario="figure-nine")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"envs": 0},
        {"trajs": 0},
        {"duration": 0.0},
        {"mass_range": (-1.0, 2.0)},
        {"mass_range": (3.0, 2.0)},
        {"com_range": (0.3, -0.3)},
    ],
    ids=str,
)
def test_scenario_config_refuses_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        ScenarioConfig(**kwargs)  # type: ignore[arg-type]


# --- chirp --------------------------------------------------------------------------------
def test_chirp_payloads_are_inside_the_configured_box(panda_spec: RobotSpec) -> None:
    cfg = ScenarioConfig(envs=25, trajs=2, seed=3, mass_range=(0.5, 2.5), com_range=(-0.1, 0.2))
    eps = make_episodes("chirp", panda_spec, cfg)
    assert len(eps) == 50
    assert {(e.env_id, e.traj_id) for e in eps} == {(i, j) for i in range(1, 26) for j in (0, 1)}
    masses = np.array([e.payload.mass for e in eps])
    coms = np.array([e.payload.com for e in eps])
    assert masses.min() >= 0.5 and masses.max() <= 2.5
    assert coms.min() >= -0.1 and coms.max() <= 0.2
    assert np.ptp(masses) > 1.0  # spread, not one value
    # One payload per environment, shared by its trajectories; distinct references.
    for env in range(1, 26):
        a, b = (e for e in eps if e.env_id == env)
        assert a.payload == b.payload
        assert a.seed != b.seed
    assert all(e.duration == ExcitationConfig().period for e in eps)
    assert all(not e.events and e.pendulum is None for e in eps)


def test_chirp_is_a_function_of_the_seed(panda_spec: RobotSpec) -> None:
    cfg = ScenarioConfig(envs=3, trajs=2, seed=11, duration=2.0)
    t = np.linspace(0.0, 2.0, 41)
    # The factory itself (not the cache) twice: equal draws and equal references.
    a, b = chirp_module.chirp(panda_spec, cfg), chirp_module.chirp(panda_spec, cfg)
    for x, y in zip(a, b, strict=True):
        assert (x.payload, x.seed, x.duration) == (y.payload, y.seed, 2.0)
        for u, v in zip(x.reference.evaluate(t), y.reference.evaluate(t), strict=True):
            np.testing.assert_array_equal(u, v)
    other = chirp_module.chirp(panda_spec, ScenarioConfig(envs=3, trajs=2, seed=12, duration=2.0))
    assert {e.payload for e in other}.isdisjoint({e.payload for e in a})


@pytest.mark.parametrize("seed", [0, 1, 42])
def test_chirp_never_replays_the_training_draws(panda_spec: RobotSpec, seed: int) -> None:
    envs, trajs = 20, 3
    eval_eps = make_episodes("chirp", panda_spec, ScenarioConfig(envs=envs, trajs=trajs, seed=seed))
    collect = CollectConfig(envs=envs, trajs=trajs, seed=seed)
    train_masses = {env_payload(collect, e).mass for e in range(envs + 1)}
    train_seeds = {episode_seed(collect, e, j) for e in range(envs + 1) for j in range(trajs)}
    assert {e.payload.mass for e in eval_eps}.isdisjoint(train_masses)
    assert {e.seed for e in eval_eps}.isdisjoint(train_seeds)
    # The same environment index gives a different payload in the two streams.
    for e in eval_eps:
        assert e.payload != env_payload(collect, e.env_id)


# --- lemniscate ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lemniscate_eps(panda_spec: RobotSpec) -> list[scn.EpisodeSpec]:
    return make_episodes("lemniscate", panda_spec, LEMNISCATE_CONFIG)


def test_lemniscate_episodes_and_payloads(lemniscate_eps: list[scn.EpisodeSpec]) -> None:
    assert [e.payload for e in lemniscate_eps] == [
        Payload(m, lemniscate_module.LEMNISCATE_COM) for m in (0.3, 1.3, 2.3)
    ]
    assert len({id(e.reference) for e in lemniscate_eps}) == 1  # one IK solve, three loads
    assert all(e.duration == 3.0 for e in lemniscate_eps)


def test_lemniscate_default_duration_is_three_periods_after_the_ramp(
    panda_spec: RobotSpec, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Only the episode list is checked: skip the IK by stubbing the path solver.
    import cadelac.trajectories.ik as ik

    monkeypatch.setattr(
        ik, "solve_ik_path", lambda nom, p, rot, q0, **kw: np.tile(q0, (p.shape[0], 1))
    )
    eps = lemniscate_module.lemniscate(panda_spec, ScenarioConfig())
    assert eps[0].duration == pytest.approx(3.0 / 0.7 + 1.0)


def test_lemniscate_follows_paper_eq9(
    lemniscate_eps: list[scn.EpisodeSpec], panda_nominal: NominalModel
) -> None:
    ref = lemniscate_eps[0].reference
    home = np.array(lemniscate_module.LEMNISCATE_Q0)
    pose0 = panda_nominal.ee_pose(home)
    # Off the 10 ms IK knots too: the spline between them must stay on the curve.
    t = np.arange(lemniscate_module.LEMNISCATE_RAMP, 3.0, 0.0037)
    q, _, _ = ref.evaluate(t)
    w = 2 * np.pi * 0.7
    expected = pose0.position + np.stack(
        [np.zeros_like(t), 0.40 * np.sin(w * t) * np.cos(w * t), 0.15 * np.sin(w * t)], axis=1
    )
    err = np.linalg.norm(panda_nominal.ee_position_batch(q) - expected, axis=1)
    assert err.max() < 1e-4
    # Position-only IK: joint 7 does not move the flange origin, so it stays where it was.
    assert np.abs(q[:, 6] - home[6]).max() < 1e-6
    # It starts at its start pose, at rest, and stays inside the joint limits.
    q0, qd0, _ = ref.evaluate(np.array([0.0]))
    np.testing.assert_allclose(q0[0], home, atol=1e-6)
    assert np.abs(qd0).max() < 1e-3
    qa, _, _ = ref.evaluate(np.arange(0.0, 3.0, 0.01))
    spec = panda_nominal.spec
    assert np.all(qa >= spec.q_lower) and np.all(qa <= spec.q_upper)


def test_lemniscate_stays_within_the_training_speed_bound(
    lemniscate_eps: list[scn.EpisodeSpec], panda_spec: RobotSpec
) -> None:
    # After the ramp-in the joint references stay within the 2 rad/s the data covers
    # (panda_spec.qd_max, the paper's data-collection bound), with joint 7 at rest.
    t = np.arange(
        lemniscate_module.LEMNISCATE_RAMP, 3.0, 0.001
    )  # the fixture's 3 s: ~3 figure-eight halves
    _, qd, _ = lemniscate_eps[0].reference.evaluate(t)
    peaks = np.abs(qd).max(axis=0)
    assert np.all(peaks <= panda_spec.qd_limit), peaks
    assert peaks[6] < 1e-6
    # Still a fast figure eight: the shoulder and elbow joints all move at well over 1 rad/s.
    assert np.all(peaks[:4] > 1.4) and peaks.max() > 1.7, peaks


def test_scenarios_run_in_the_papers_mode_by_default() -> None:
    assert scn.default_mode("chirp") == "direct"
    assert scn.default_mode("lemniscate") == "robot"
    assert scn.default_mode("pick-place") == "robot"


def test_lemniscate_derivatives_match_finite_differences(
    lemniscate_eps: list[scn.EpisodeSpec],
) -> None:
    # Away from the knots (the spline's third derivative jumps there).
    t = np.arange(0.1, 2.9, 0.0731) + 0.0013
    err_v, err_a = fd_check(lemniscate_eps[0].reference, t)
    assert err_v < 1e-6
    assert err_a < 1e-4


# --- pick-place ---------------------------------------------------------------------------
WAITS = [(3.5, 6.5), (10.0, 13.0), (16.5, 19.5), (23.0, 26.0)]


@pytest.fixture(scope="module")
def pick_place(panda_spec: RobotSpec) -> scn.EpisodeSpec:
    (ep,) = make_episodes("pick-place", panda_spec, ScenarioConfig())
    return ep


def test_pick_place_timeline(pick_place: scn.EpisodeSpec) -> None:
    assert pick_place.duration == 26.0
    assert pick_place.payload == NO_PAYLOAD
    assert [e.time for e in pick_place.events] == [5.0, 11.5, 18.0, 24.5]
    assert [e.payload.mass for e in pick_place.events] == [3.0, 0.0, 2.0, 0.0]
    # Each change happens mid-wait, and payload_at reflects the schedule.
    for ev, (a, b) in zip(pick_place.events, WAITS, strict=True):
        assert a < ev.time < b
    for t, m in [(0.0, 0.0), (4.99, 0.0), (5.0, 3.0), (8.0, 3.0), (11.5, 0.0), (18.0, 2.0)]:
        assert pick_place.payload_at(t).mass == m
    assert pick_place.payload_at(25.0) == NO_PAYLOAD


def test_pick_place_reference_rests_during_waits(
    pick_place: scn.EpisodeSpec, panda_nominal: NominalModel
) -> None:
    ref = pick_place.reference
    spec = panda_nominal.spec
    pose0 = panda_nominal.ee_pose(spec.q_home)
    points = ["P1", "D1", "P2", "D2"]
    moving = 0.0
    for (a, b), name in zip(WAITS, points, strict=True):
        q, qd, qdd = ref.evaluate(np.linspace(a, b, 31))
        assert np.abs(qd).max() == 0.0 and np.abs(qdd).max() == 0.0
        assert np.ptp(q, axis=0).max() == 0.0
        # At the documented pose, orientation held.
        pose = panda_nominal.ee_pose(q[0])
        np.testing.assert_allclose(
            pose.position,
            pose0.position + np.asarray(pick_place_module.PICK_PLACE_POINTS[name]),
            atol=1e-4,
        )
        assert np.linalg.norm(pin.log3(pose0.rotation.T @ pose.rotation)) < 1e-4
    t = np.arange(0.0, 26.0, 0.01)
    q, qd, _ = ref.evaluate(t)
    moving = float(np.sum(np.abs(qd).max(axis=1) > 0) * 0.01)
    assert moving == pytest.approx(14.0, abs=0.05)  # 14 s of motion, 12 s of waits
    assert np.all(q >= spec.q_lower) and np.all(q <= spec.q_upper)
    np.testing.assert_allclose(q[0], spec.q_home)
    err_v, err_a = fd_check(ref, np.arange(0.05, 26.0, 0.173))
    assert err_v < 1e-6 and err_a < 1e-4


# --- swing --------------------------------------------------------------------------------
def test_swing_is_the_lemniscate_with_a_hanging_2kg_weight(
    panda_spec: RobotSpec, lemniscate_eps: list[scn.EpisodeSpec]
) -> None:
    (ep,) = make_episodes("swing", panda_spec, LEMNISCATE_CONFIG)
    assert ep.payload == NO_PAYLOAD and not ep.events
    assert ep.pendulum == PendulumPayload(2.0, length=0.15)
    assert ep.reference is lemniscate_eps[0].reference  # the same IK solution, shared
    assert ep.duration == 3.0
