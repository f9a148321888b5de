"""Closed-loop rollouts: what is applied, what is logged, and how failure is recorded.

The logged residual is ``tau - RNEA_nom(q, qd, Δqd/dt)``; a controller that knows the
payload (oracle) predicts it to a few per cent and tracks better than the nominal MPC; the
nominal MPC predicts zero, so its residual error is the residual itself. Payload events
change the simulated load at their sample; in robot mode the applied torque is the
feed-forward plus the 1 kHz PD; a rollout that runs away is cut, flagged and still counted.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cadelac.evaluate.rollout import PAPER_KD, PAPER_KP, RolloutResult, RolloutSettings, rollout
from cadelac.policies import PolicyContext, PolicyStep, make_policy
from cadelac.results import aggregate, episode_metrics
from cadelac.robot import NO_PAYLOAD, NominalModel, Payload, RobotSpec
from cadelac.scenarios import EpisodeSpec, PayloadEvent, ScenarioConfig, make_episodes
from cadelac.sim import ArmSim, SimConfig
from cadelac.sim.pendulum import PendulumPayload

DT = 0.02
LOAD = Payload(3.0, (0.05, -0.05, 0.1))


class SpyPolicy:
    """The LQR baseline, recording what the rollout tells it."""

    name = "spy"

    def __init__(self, nominal: NominalModel, tau: np.ndarray | None = None) -> None:
        self._lqr = make_policy("lqr", PolicyContext(nominal, DT, 12))
        self.fixed_tau = tau
        self.acts = 0
        self.payloads: list[tuple[int, Payload]] = []
        self.tau_prev: list[np.ndarray | None] = []

    def reset(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.acts = 0

    def act(self, q, qd, q_ref, qd_ref, qdd_ref, tau_prev):  # type: ignore[no-untyped-def]
        assert q_ref.shape == (13, 7) and qd_ref.shape == (13, 7) and qdd_ref.shape == (13, 7)
        self.acts += 1
        self.tau_prev.append(None if tau_prev is None else tau_prev.copy())
        if self.fixed_tau is not None:
            return PolicyStep(self.fixed_tau.copy(), 0.1, 0.05)
        return self._lqr.act(q, qd, q_ref, qd_ref, qdd_ref, tau_prev)

    def predicted_residual(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        # Tags each prediction with the number of decisions taken so far (the context age).
        return np.full(7, float(self.acts))

    def context(self) -> np.ndarray | None:
        # A latent context tagged the same way: the logged z must be that of the decision.
        return np.full(2, float(self.acts))

    def set_true_payload(self, payload: Payload) -> None:
        self.payloads.append((self.acts, payload))


@pytest.fixture(scope="module")
def sim(panda_spec: RobotSpec, panda_nominal: NominalModel) -> ArmSim:
    return ArmSim(panda_spec, SimConfig(world="ideal"), nominal=panda_nominal)


@pytest.fixture(scope="module")
def chirp_episode(panda_spec: RobotSpec) -> EpisodeSpec:
    (ep,) = make_episodes("chirp", panda_spec, ScenarioConfig(envs=1, trajs=1, seed=5))
    return replace(ep, duration=1.0, payload=LOAD)


@pytest.fixture(scope="module")
def mpc_runs(
    sim: ArmSim, panda_nominal: NominalModel, chirp_episode: EpisodeSpec
) -> dict[str, RolloutResult]:
    out = {}
    for name in ("nominal", "oracle"):
        policy = make_policy(name, PolicyContext(panda_nominal, DT, 12))
        out[name] = rollout(sim, panda_nominal, policy, chirp_episode, RolloutSettings())
    return out


def test_logged_residual_is_torque_minus_nominal_inverse_dynamics(
    mpc_runs: dict[str, RolloutResult], panda_nominal: NominalModel
) -> None:
    rec = mpc_runs["nominal"].record
    assert rec.num_samples == 50 and not mpc_runs["nominal"].diverged
    qdd = np.diff(np.vstack([rec.q, rec.q[-1:]]), axis=0)  # shape only
    assert qdd.shape == rec.qdd.shape
    # qdd is the forward difference of the logged velocities (the last needs qd at T).
    np.testing.assert_allclose(rec.qdd[:-1], np.diff(rec.qd, axis=0) / DT, atol=1e-9)
    tau_nom = panda_nominal.rnea_batch(rec.q, rec.qd, rec.qdd)
    np.testing.assert_allclose(rec.tau_nom, tau_nom, atol=1e-9)
    np.testing.assert_allclose(rec.tau_res, rec.tau - tau_nom, atol=1e-9)
    # The payload is really there: the residual is far from zero.
    assert np.sqrt(np.mean(rec.tau_res**2, axis=0)).max() > 3.0


def test_nominal_predicts_no_residual(mpc_runs: dict[str, RolloutResult]) -> None:
    r = mpc_runs["nominal"]
    assert np.all(r.record.extra_arrays["tau_pred"] == 0.0)
    m = episode_metrics(r.record, r.diverged)
    assert m.residual_rmse == m.residual_rms_actual


def test_oracle_predicts_the_residual_and_tracks_better(
    mpc_runs: dict[str, RolloutResult],
) -> None:
    m_nom = episode_metrics(mpc_runs["nominal"].record, False)
    m_orc = episode_metrics(mpc_runs["oracle"].record, False)
    actual = np.asarray(m_orc.residual_rms_actual)
    err = np.asarray(m_orc.residual_rmse)
    # It knows the payload: the residual it predicts is off by a few per cent of its size
    # (what remains is the finite-difference acceleration within the 20 ms hold).
    assert np.all(err <= 0.05 * actual + 0.02)
    assert m_orc.ee_rmse < 0.2 * m_nom.ee_rmse
    assert np.mean(m_orc.position_rmse) < 0.2 * np.mean(m_nom.position_rmse)
    assert mpc_runs["oracle"].statuses == {"ok": 50}
    assert mpc_runs["oracle"].record.payload_mass == 3.0


def test_predicted_residual_uses_the_context_of_that_step(
    sim: ArmSim, panda_nominal: NominalModel, chirp_episode: EpisodeSpec
) -> None:
    spy = SpyPolicy(panda_nominal)
    r = rollout(
        sim,
        panda_nominal,
        spy,
        replace(chirp_episode, duration=0.2),
        RolloutSettings(warmup_steps=0),
    )
    # Sample j is predicted after j + 1 decisions: with the context used at step j.
    np.testing.assert_array_equal(r.record.extra_arrays["tau_pred"][:, 0], np.arange(1, 11))
    # The logged context of sample j is the one decision j used, the same as its prediction's.
    np.testing.assert_array_equal(
        r.record.extra_arrays["z"], np.repeat(np.arange(1, 11), 2).reshape(10, 2)
    )
    # tau_prev is the torque applied over the previous period (none at k = 0).
    assert spy.tau_prev[0] is None
    for k in range(1, 10):
        np.testing.assert_array_equal(spy.tau_prev[k], r.record.tau[k - 1])


def test_payload_events_change_the_load_at_their_sample(
    sim: ArmSim, panda_nominal: NominalModel, chirp_episode: EpisodeSpec
) -> None:
    pick = Payload(2.0, (0.0, 0.0, 0.1))
    ep = replace(
        chirp_episode,
        payload=NO_PAYLOAD,
        duration=1.0,
        events=(PayloadEvent(0.3, pick), PayloadEvent(0.7, NO_PAYLOAD)),
    )
    spy = SpyPolicy(panda_nominal)
    r = rollout(sim, panda_nominal, spy, ep, RolloutSettings(warmup_steps=0))
    mass = r.record.extra_arrays["payload_mass_t"]
    expected = np.where((np.arange(50) >= 15) & (np.arange(50) < 35), 2.0, 0.0)
    np.testing.assert_array_equal(mass, expected)
    # The policy is told before its decision at the event's sample.
    assert spy.payloads == [(0, NO_PAYLOAD), (15, pick), (35, NO_PAYLOAD)]
    np.testing.assert_array_equal(r.record.extra_attrs["event_times"], [0.3, 0.7])
    np.testing.assert_array_equal(r.record.extra_attrs["event_masses"], [2.0, 0.0])
    np.testing.assert_array_equal(r.record.extra_attrs["event_coms"], [[0, 0, 0.1], [0, 0, 0]])
    # Physics: while loaded the residual is the payload's inverse dynamics (to a few %: the
    # finite-difference acceleration over the 20 ms hold),
    # and without it only that discretisation share is left.
    rec = r.record
    loaded = panda_nominal.with_payload(pick)
    k = slice(16, 34)
    model_res = loaded.rnea_batch(rec.q[k], rec.qd[k], rec.qdd[k]) - rec.tau_nom[k]
    scale = np.abs(model_res).max()
    assert scale > 2.0
    assert np.abs(rec.tau_res[k] - model_res).max() < 0.05 * scale
    assert np.abs(rec.tau_res[:14]).max() < 0.05 * scale
    assert np.abs(rec.tau_res[36:]).max() < 0.05 * scale


def test_direct_mode_applies_the_policy_torque(
    mpc_runs: dict[str, RolloutResult],
) -> None:
    rec = mpc_runs["nominal"].record
    np.testing.assert_array_equal(rec.tau, rec.extra_arrays["tau_ff"])


def test_robot_mode_adds_the_1khz_pd(
    sim: ArmSim, panda_nominal: NominalModel, chirp_episode: EpisodeSpec
) -> None:
    ep = replace(chirp_episode, duration=0.6)
    r = rollout(
        sim,
        panda_nominal,
        make_policy("lqr", PolicyContext(panda_nominal, DT, 12)),
        ep,
        RolloutSettings(mode="robot"),
    )
    rec = r.record
    assert not r.diverged and rec.extra_attrs["mode"] == "robot"
    pd = rec.tau - rec.extra_arrays["tau_ff"]
    assert np.abs(pd).max() > 0.05
    # Averaged over the period it is Kp e + Kd ė at the period's start, to first order in dt.
    pd0 = np.asarray(PAPER_KP) * (rec.q_ref - rec.q) + np.asarray(PAPER_KD) * (rec.qd_ref - rec.qd)
    assert np.abs(pd - pd0).max() < 0.35 * np.abs(pd0).max()
    assert np.corrcoef(pd.ravel(), pd0.ravel())[0, 1] > 0.9


def test_diverging_rollout_is_flagged_kept_and_finite(
    sim: ArmSim,
    panda_nominal: NominalModel,
    chirp_episode: EpisodeSpec,
    mpc_runs: dict[str, RolloutResult],
) -> None:
    spec = panda_nominal.spec
    runaway = SpyPolicy(panda_nominal, tau=spec.tau_limit * 10.0)  # clamped to the limit
    r = rollout(sim, panda_nominal, runaway, chirp_episode, RolloutSettings())
    assert r.diverged and r.record.extra_attrs["diverged"] is True
    assert 1 <= r.record.num_samples < 50
    np.testing.assert_array_equal(r.record.tau, np.tile(spec.tau_limit, (r.record.num_samples, 1)))
    for name in ("q", "qd", "qdd", "tau", "tau_res"):
        assert np.all(np.isfinite(r.record.array(name)))
    assert all(np.all(np.isfinite(a)) for a in r.record.extra_arrays.values())
    # In the aggregate it is counted and averaged in, not dropped.
    bad = episode_metrics(r.record, r.diverged)
    good = episode_metrics(mpc_runs["nominal"].record, False)
    agg = aggregate([bad, good])
    assert agg.episodes == 2 and agg.diverged == 1
    assert agg.ee_rmse == pytest.approx((bad.ee_rmse + good.ee_rmse) / 2)
    np.testing.assert_allclose(
        agg.position_rmse,
        (np.asarray(bad.position_rmse) + np.asarray(good.position_rmse)) / 2,
    )


class LateRunaway(SpyPolicy):
    """The LQR for the warm-up and the first scored samples, then the torque limit."""

    def act(self, q, qd, q_ref, qd_ref, qdd_ref, tau_prev):  # type: ignore[no-untyped-def]
        step = super().act(q, qd, q_ref, qd_ref, qdd_ref, tau_prev)
        return PolicyStep(self.limit.copy(), 0.1, 0.05) if self.acts > 20 else step


def test_the_period_that_blew_up_is_not_scored(
    sim: ArmSim, panda_nominal: NominalModel, chirp_episode: EpisodeSpec
) -> None:
    """Every state a diverged record stands on, the last sample's closing state
    ``qd + qdd dt`` included, is inside the divergence bound (20 rad/s)."""
    policy = LateRunaway(panda_nominal)
    policy.limit = panda_nominal.spec.tau_limit.copy()
    r = rollout(sim, panda_nominal, policy, chirp_episode, RolloutSettings())
    rec = r.record
    assert r.diverged and 1 < rec.num_samples < 50
    closing = rec.qd[-1] + rec.qdd[-1] * DT
    assert np.abs(rec.qd).max() <= 20.0 and np.abs(closing).max() <= 20.0
    assert np.all(np.isfinite(rec.extra_arrays["tau_pred"]))
    # The prediction of the last scored sample was made (the spy tags it with its age).
    assert rec.extra_arrays["tau_pred"][-1, 0] > 0.0


# --- swing --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def swing_runs(
    panda_spec: RobotSpec, panda_nominal: NominalModel
) -> tuple[RolloutResult, RolloutResult]:
    (ep,) = make_episodes("swing", panda_spec, ScenarioConfig(duration=2.0))
    sim = ArmSim(panda_spec, SimConfig(world="ideal", pendulum=True), nominal=panda_nominal)
    lqr = make_policy("lqr", PolicyContext(panda_nominal, DT, 12))
    swinging = rollout(sim, panda_nominal, lqr, ep, RolloutSettings(warmup_steps=0))
    # The same weight clamped at the pivot: the rigid model a payload-aware controller has.
    rigid = replace(ep, pendulum=None, payload=ep.pendulum.as_rigid())  # type: ignore[union-attr]
    return swinging, rollout(sim, panda_nominal, lqr, rigid, RolloutSettings(warmup_steps=0))


def test_swing_pendulum_swings_and_the_residual_varies(
    swing_runs: tuple[RolloutResult, RolloutResult], panda_nominal: NominalModel
) -> None:
    swinging, rigid = swing_runs
    rec = swinging.record
    assert not swinging.diverged and rec.num_samples == 100
    angle = rec.extra_arrays["pendulum_angle"]
    assert angle.shape == (100, 2)
    assert np.abs(angle[0]).max() == 0.0  # starts hanging still
    assert np.abs(angle).max() > 0.3 and np.ptp(angle[:, 0]) > 0.3
    assert np.abs(angle).max() < np.pi / 2  # a strap: stays below the pivot's horizontal
    # Logged as its rigid equivalent, 2 kg at the pivot.
    assert rec.payload_mass == 2.0
    np.testing.assert_array_equal(rec.extra_arrays["payload_mass_t"], np.full(100, 2.0))

    # What a rigid 2 kg at the pivot explains of each residual: nearly all of it when the
    # weight is clamped there (the rest is the finite-difference acceleration of this fast
    # motion), little of the swinging one's. That rest varies in time, several N·m.
    at_pivot = panda_nominal.with_payload(Payload(2.0))

    def unexplained(r: RolloutResult) -> np.ndarray:
        e = r.record
        return e.tau_res - (at_pivot.rnea_batch(e.q, e.qd, e.qdd) - e.tau_nom)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x**2)))

    swing_rest = unexplained(swinging)[25:]  # after the ramp-in
    rigid_rest = unexplained(rigid)[25:]
    assert rms(rigid_rest) < 0.2 * rms(rigid.record.tau_res[25:])
    assert rms(swing_rest) > 0.6 * rms(rec.tau_res[25:])
    assert rms(swing_rest) > 4 * rms(rigid_rest)
    assert swing_rest.std(axis=0).max() > 3.0  # N·m, time-varying


def test_empty_pendulum_world_rolls_out_like_the_plain_one(
    panda_spec: RobotSpec,
    panda_nominal: NominalModel,
    sim: ArmSim,
    chirp_episode: EpisodeSpec,
) -> None:
    ep = replace(chirp_episode, duration=0.4)
    lqr = make_policy("lqr", PolicyContext(panda_nominal, DT, 12))
    with_slot = ArmSim(panda_spec, SimConfig(world="ideal", pendulum=True), nominal=panda_nominal)
    a = rollout(sim, panda_nominal, lqr, ep, RolloutSettings()).record
    b = rollout(with_slot, panda_nominal, lqr, ep, RolloutSettings()).record
    np.testing.assert_allclose(b.q, a.q, atol=1e-12)
    np.testing.assert_allclose(b.tau, a.tau, atol=1e-9)
    assert "pendulum_angle" not in b.extra_arrays
    # And a massless pendulum in an episode is no load at all.
    c = rollout(
        with_slot, panda_nominal, lqr, replace(ep, pendulum=PendulumPayload(0.0)), RolloutSettings()
    ).record
    np.testing.assert_allclose(c.q, a.q, atol=1e-12)
