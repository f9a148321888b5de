"""The residual's joint-friction term, a per-joint dissipative torque (not in the paper).

    d~(qd) = b ⊙ qd + f ⊙ tanh(qd / v_s)                                          [N·m]
    b >= 0 [N·m·s/rad] (viscous),  f >= 0 [N·m] (Coulomb),  v_s > 0 [rad/s]

The residual's torque becomes ``tau~ = H~ qdd + c~ + g~ + d~``. Why: the Euler-Lagrange
terms of the DeLaN are conservative (``qdᵀ (dH~/dt qd / 2 - c~) = 0`` and ``g~`` is a
gradient), so without ``d~`` the joints' viscous and Coulomb friction (franky-sim's FR3:
0.21 N·m·s/rad and up to 1.137 N·m, :mod:`cadelac.robot.joints`) can only be absorbed by the
context ``z``, which then follows the motion instead of describing the payload. Every joint's
``d~_i`` depends on its own ``qd_i`` only, ``qd_i d~_i >= 0`` (it never adds energy), and
it does not depend on ``z`` (friction does not change with the payload in the simulated
world). ``tanh(qd / v_s)`` is the smooth stand-in of ``sign(qd)`` that the MPC's
derivatives need: its slope at rest, ``f / v_s``, stays well inside what RK4 at the MPC's
20 ms integrates (``f / (v_s H_ii) ≈ 31 /s`` on the FR3's joint 7 at ``v_s = 0.1``).

This module holds the one CasADi expression of ``d~``; the torch model
(:class:`cadelac.dynamics.delan.ResidualDeLaN`) and the C kernel
(:mod:`cadelac.codegen.delan_kernel`) are tested against it.
"""

from __future__ import annotations

import casadi as ca


def friction_expr(b: ca.SX | ca.DM, f: ca.SX | ca.DM, v_s: float, qd: ca.SX) -> ca.SX:
    """``d~ = b ⊙ qd + f ⊙ tanh(qd / v_s)`` (nq,) [N·m] for non-negative ``b``, ``f`` (nq,)."""
    return b * qd + f * ca.tanh(qd / v_s)
