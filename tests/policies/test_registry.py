"""One registry of policies for eval and deploy; each policy declares its options, and an
unknown or bad option is refused in one place with the valid ones."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from cadelac.errors import ConfigError
from cadelac.policies import (
    Policy,
    PolicyContext,
    PolicyStep,
    available_policies,
    check_policy_options,
    make_policy,
    policy_class,
    register_policy,
)
from cadelac.policies.registry import _POLICIES
from cadelac.robot import NominalModel, get_robot

NOMINAL = NominalModel(get_robot("panda"))
VM = {"build": {"compile": False}}  # the CasADi VM: nothing to compile


def test_the_registered_controllers() -> None:
    assert available_policies() == [
        "cadelac",
        "ekf",
        "ekf-paper",
        "lqr",
        "nominal",
        "oracle",
        "rls",
    ]
    for name in available_policies():
        cls = policy_class(name)
        assert issubclass(cls, Policy) and cls.name == name
    assert policy_class("cadelac").NEEDS_RUN
    assert not any(
        policy_class(n).NEEDS_RUN for n in ("nominal", "ekf", "ekf-paper", "oracle", "lqr", "rls")
    )


def test_each_policy_declares_its_options() -> None:
    assert {n: policy_class(n).OPTIONS for n in available_policies()} == {
        "cadelac": ("mpc", "z_cutoff_hz", "context"),
        "ekf": ("mpc", "ekf"),
        "ekf-paper": ("mpc", "ekf"),
        "lqr": ("lqr",),
        "nominal": ("mpc",),
        "oracle": ("mpc",),
        "rls": ("mpc", "rls"),
    }


@pytest.mark.parametrize(
    ("name", "options", "expect"),
    [
        ("nominal", {"foo": 1}, "unknown --option 'foo' for nominal; valid: mpc"),
        ("lqr", {"mpc": {}}, "unknown --option 'mpc' for lqr; valid: lqr"),
        ("lqr", {"lqr": {"position_weight": -1.0}}, "position_weight must be > 0"),
        ("nominal", {"mpc": {"bogus": 1}}, "unknown --option mpc key 'bogus'"),
        ("ekf", {"mpc": {"horizon": 3}}, "horizon and dt are the deploy loop's"),
        ("oracle", {"mpc": 3}, "must be a mapping"),
        ("rls", {"rls": {"forgetting": 1.5}}, "forgetting must be > 0 and <= 1"),
        ("rls", {"rls": {"forgetting": 0.0}}, "forgetting"),
        ("rls", {"rls": {"noise_std": -1.0}}, "noise_std"),
        ("rls", {"rls": {"lambda": 0.9}}, "unknown --option rls key 'lambda'"),
        ("rls", {"rls": 0.99}, "must be a mapping"),
        ("ekf", {"ekf": {"q_force": -1.0}}, "q_force"),
        ("ekf-paper", {"ekf": {"bogus": 1}}, "unknown --option ekf key 'bogus'"),
        ("nominal", {"mpc": {"qp_max_iter": 1.5}}, "--option mpc:"),
        ("nominal", {"z_cutoff_hz": 2}, "valid: mpc"),
        ("cadelac", {"z_cutoff_hz": float("nan")}, "z_cutoff_hz"),
        ("cadelac", {"z_cutoff_hz": 100}, "z_cutoff_hz must be in (0, 25] Hz"),
        ("cadelac", {"context": "truth"}, "context must be one of encoder, payload"),
        ("no-such", {}, "unknown controller 'no-such'; available: cadelac, ekf, ekf-paper"),
    ],
)
def test_bad_options_are_refused(name: str, options: dict[str, Any], expect: str) -> None:
    with pytest.raises(ConfigError) as info:
        check_policy_options(name, options, dt=0.02, horizon=12)
    assert expect in str(info.value)


def test_good_options_pass() -> None:
    check_policy_options(
        "cadelac", {"mpc": {"qp_mode": "robust"}, "z_cutoff_hz": 25}, dt=0.02, horizon=12
    )
    check_policy_options("lqr", None, dt=0.02, horizon=12)
    check_policy_options("lqr", {"lqr": {"position_weight": 1e4}}, dt=0.02, horizon=12)


def test_the_lqr_option_sets_the_gains() -> None:
    """``-o lqr.position_weight=1e4`` gives the project's earlier, stiffer baseline."""
    paper = make_policy("lqr", PolicyContext(NOMINAL, 0.02, 12))
    stiff = make_policy(
        "lqr", PolicyContext(NOMINAL, 0.02, 12, options={"lqr": {"position_weight": 1e4}})
    )
    k_paper, k_stiff = (p._lqr.K[0, 7] for p in (paper, stiff))  # type: ignore[attr-defined]
    assert k_stiff > 5.0 * k_paper > 0.0


def test_make_policy_checks_the_options_before_building() -> None:
    with pytest.raises(ConfigError, match="unknown --option 'foo'"):
        make_policy("lqr", PolicyContext(NOMINAL, 0.02, 12, options={"foo": 1}))
    with pytest.raises(ConfigError, match="needs --run DIR"):
        make_policy("cadelac", PolicyContext(NOMINAL, 0.02, 12))


def test_register_policy_takes_policy_classes_only() -> None:
    with pytest.raises(TypeError):
        register_policy("bad")(object)  # type: ignore[type-var]

    @register_policy("hold")
    class Hold(Policy):
        name = "hold"

        def act(self, q, qd, q_ref, qd_ref, qdd_ref, tau_prev) -> PolicyStep:  # type: ignore[no-untyped-def]
            return PolicyStep(np.zeros(7), 0.0, 0.0)

    try:
        p = make_policy("hold", PolicyContext(NOMINAL, 0.02, 12))
        # The base class's default hooks.
        assert p.warmup_steps == 1
        np.testing.assert_array_equal(p.predicted_residual(np.ones(7), np.ones(7), np.ones(7)), 0)
        p.reset(np.zeros(7), np.zeros(7))
    finally:
        del _POLICIES["hold"]


def test_mpc_policies_step_and_predict() -> None:
    """Each MPC policy runs a step with its own keywords only, and predicts its residual:
    zero (nominal), ``-tau_ext`` (EKF), the payload's inverse dynamics (oracle)."""
    from cadelac.robot import Payload

    q0 = NOMINAL.spec.q_home.copy()
    refs = np.tile(q0, (13, 1)), np.zeros((13, 7)), np.zeros((13, 7))
    rest = np.zeros(7)
    for name in ("nominal", "ekf", "oracle"):
        p = make_policy(name, PolicyContext(NOMINAL, 0.02, 12, options={"mpc": VM}))
        load = Payload(2.0, (0.0, 0.0, 0.1))
        p.set_true_payload(load)
        p.reset(q0, rest)
        step = p.act(q0, rest, *refs, None)
        step = p.act(q0, rest, *refs, step.tau)
        assert step.status == "ok" and step.total_ms >= step.model_ms > 0
        pred = p.predicted_residual(q0, rest, rest)
        if name == "nominal":
            np.testing.assert_array_equal(pred, 0)
        elif name == "oracle":
            expect = NOMINAL.with_payload(load).rnea(q0, rest, rest) - NOMINAL.rnea(q0, rest, rest)
            np.testing.assert_allclose(pred, expect)
        else:
            assert pred.shape == (7,) and np.all(np.isfinite(pred))
