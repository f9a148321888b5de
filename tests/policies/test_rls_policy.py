"""``rls`` in closed loop: the online payload estimate reaches the true payload, and then the
MPC predicts with the oracle's model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cadelac.evaluate.rollout import RolloutSettings, rollout
from cadelac.policies import PolicyContext, make_policy
from cadelac.policies.rls import RLSMPCPolicy
from cadelac.robot import NominalModel, Payload, RobotSpec
from cadelac.scenarios import ScenarioConfig, make_episodes
from cadelac.sim import ArmSim, SimConfig

VM = {"build": {"compile": False}}


def test_rls_policy_identifies_a_static_payload_in_closed_loop(panda_spec: RobotSpec) -> None:
    """Realistic world (armature, friction, sensor noise), chirp reference, 2.2 kg at an
    offset: after 4 s its point-mass estimate is within 5 % in mass and 2 cm in CoM, and the
    residual it predicts is the oracle's for that estimate."""
    nominal = NominalModel.for_world(panda_spec, "realistic")
    payload = Payload(2.2, (0.08, -0.05, 0.1))
    (ep,) = make_episodes("chirp", panda_spec, ScenarioConfig(envs=1, trajs=1, seed=11))
    ep = replace(ep, duration=4.0, payload=payload)
    sim = ArmSim(panda_spec, SimConfig(world="realistic"), nominal=nominal, seed=2)
    policy = make_policy("rls", PolicyContext(nominal, 0.02, 12, options={"mpc": VM}))
    assert isinstance(policy, RLSMPCPolicy)
    r = rollout(sim, nominal, policy, ep, RolloutSettings())
    assert not r.diverged
    est = policy.payload_estimate
    assert est.mass == pytest.approx(payload.mass, rel=0.05)
    assert np.linalg.norm(est.com_array - payload.com_array) < 0.02
    q, qd, qdd = nominal.spec.q_home, np.full(7, 0.3), np.full(7, 1.0)
    expected = nominal.with_payload(est).rnea(q, qd, qdd) - nominal.rnea(q, qd, qdd)
    np.testing.assert_allclose(policy.predicted_residual(q, qd, qdd), expected)
    # reset forgets the payload.
    policy.reset(nominal.spec.q_home, np.zeros(7))
    assert policy.payload_estimate.mass == 0.0
