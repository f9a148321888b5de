"""Controllers in closed loop: one :class:`Policy` base class, one class per controller, one
registry, and the hardware law; used by both ``cadelac eval`` and ``cadelac deploy``.

    from cadelac.policies import PolicyContext, make_policy
    policy = make_policy("nominal", PolicyContext(nominal, dt=0.02, horizon=12))
    policy.reset(q, qd)
    step = policy.act(q, qd, q_ref, qd_ref, qdd_ref, tau_prev)   # refs: (N + 1, nq)

Registered: ``nominal``, ``ekf`` (tuned wrench EKF), ``ekf-paper`` (the paper's force EKF),
``rls`` (online payload least squares), ``oracle``, ``cadelac`` (the MPCs of
:mod:`cadelac.control`) and ``lqr`` (the data-collection LQR), loaded at the registry's
first lookup.
"""

from cadelac.policies.base import Policy, PolicyContext, PolicyStep, check_option_names
from cadelac.policies.law import PAPER_KD, PAPER_KP, hardware_torque
from cadelac.policies.registry import (
    available_policies,
    check_policy_options,
    make_policy,
    policy_class,
    register_policy,
)

__all__ = [
    "PAPER_KD",
    "PAPER_KP",
    "Policy",
    "PolicyContext",
    "PolicyStep",
    "available_policies",
    "check_option_names",
    "check_policy_options",
    "hardware_torque",
    "make_policy",
    "policy_class",
    "register_policy",
]
