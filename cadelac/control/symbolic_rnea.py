"""Recursive Newton–Euler inverse dynamics of a revolute serial arm as a CasADi SX expression.

The `pin` wheel has no ``pinocchio.casadi``, so the nominal model is rebuilt here from the
Pinocchio model's joint placements and link inertias (Featherstone's RNEA in local frames,
the same conventions as Pinocchio):

    forward pass   ω_i = R_iᵀ ω_p + s_i qd_i                     v_i = R_iᵀ (v_p + ω_p × p_i)
                   α_i = R_iᵀ α_p + s_i qdd_i + (R_iᵀ ω_p) × s_i qd_i
                   a_i = R_iᵀ (a_p + α_p × p_i) + v_i × s_i qd_i,      a_0 = -g_world
    body force     f_i = m a_i + α_i × h_i + ω_i × P_i,    P_i = m v_i + ω_i × h_i
                   n_i = I_i α_i + h_i × a_i + ω_i × L_i + v_i × P_i,  L_i = I_i ω_i + h_i × v_i
    backward pass  tau_i = s_iᵀ n_i,   f_p += R_i f_i,   n_p += R_i n_i + p_i × (R_i f_i)

(``(R_i, p_i)`` = parent ← joint placement times the joint rotation, ``h = m c`` the first
moment and ``I`` the rotational inertia about the joint origin.) A point-mass payload
(mass ``m_p`` [kg], centre ``c_p`` [m] in the end-effector frame) is an *input*, so one
compiled model serves both the nominal and the oracle controllers:

    m_7 += m_p,   h_7 += m_p c,   I_7 += m_p (|c|² 1 - c cᵀ),   c = R_f c_p + p_f

where ``(R_f, p_f)`` is the EE frame's placement in its parent joint frame.

The reflected rotor inertia of each joint (Pinocchio's ``model.armature``, ``a_i`` [kg·m²])
adds ``a_i qdd_i`` to joint ``i``'s torque, i.e. ``diag(a)`` to ``H`` (as ``pin.rnea``/``crba``
do); with zero armature the expression is exactly the rigid-body one.

Result: ``tau = (H(q) + diag(a)) qdd + C(q, qd) qd + g(q)`` [N·m] (tested against
``pin.rnea``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin

from cadelac.control.sx_linalg import cholesky_solve_sx, cholesky_sx
from cadelac.errors import ConfigError

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def _rot_axis(axis: int, q: ca.SX) -> ca.SX:
    """Rotation matrix of angle ``q`` [rad] about the unit axis ``axis`` (0, 1, 2)."""
    c, s = ca.cos(q), ca.sin(q)
    if axis == 0:
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if axis == 1:
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _skew_sq(c: ca.SX) -> ca.SX:
    """``|c|² 1 - c cᵀ`` (the rotational inertia of a unit point mass at ``c`` [m²])."""
    return ca.dot(c, c) * ca.SX.eye(3) - ca.mtimes(c, c.T)


def rnea_expression(
    model: pin.Model,
    q: ca.SX,
    qd: ca.SX,
    qdd: ca.SX,
    payload_mass: ca.SX | float = 0.0,
    payload_com: ca.SX | None = None,
    ee_frame_id: int | None = None,
) -> ca.SX:
    """Inverse dynamics ``tau(q, qd, qdd)`` [N·m] of ``model`` as an SX column (nq,).

    Args:
        model: Pinocchio model whose joints are all 1-DOF revolute about a local axis.
        q, qd, qdd: SX columns (nq,) [rad], [rad/s], [rad/s²].
        payload_mass: point mass at the EE [kg] (SX scalar or number).
        payload_com: its position in the EE frame, SX (3,) [m]; ``None`` = origin.
        ee_frame_id: Pinocchio frame of the EE (required with a payload).

    Raises:
        ConfigError: for a joint type other than revolute RX/RY/RZ.
    """
    nq = model.nq
    axes = []
    for j in model.joints[1:]:
        name = j.shortname()
        if name not in _AXES:
            raise ConfigError(f"symbolic RNEA supports revolute RX/RY/RZ joints only, got {name}")
        axes.append(_AXES[name])
    parents = [model.parents[i] for i in range(1, nq + 1)]

    # Link inertias about the joint origin: (m, h = m c, I_o).
    masses: list[ca.SX | float] = []
    firsts: list[ca.SX] = []
    rots: list[ca.SX] = []
    for i in range(1, nq + 1):
        I = model.inertias[i]
        lever = np.asarray(I.lever)
        mass = float(I.mass)
        masses.append(mass)
        firsts.append(ca.SX(mass * lever))
        rots.append(
            ca.SX(
                np.asarray(I.inertia) + mass * (lever @ lever * np.eye(3) - np.outer(lever, lever))
            )
        )
    if payload_com is not None or not (isinstance(payload_mass, float) and payload_mass == 0.0):
        if ee_frame_id is None:
            raise ConfigError("a payload needs the end-effector frame id")
        frame = model.frames[ee_frame_id]
        k = frame.parentJoint - 1
        com = ca.SX.zeros(3) if payload_com is None else payload_com
        c_j = ca.mtimes(ca.SX(frame.placement.rotation), com) + ca.SX(frame.placement.translation)
        masses[k] = masses[k] + payload_mass
        firsts[k] = firsts[k] + payload_mass * c_j
        rots[k] = rots[k] + payload_mass * _skew_sq(c_j)

    g_world = np.asarray(model.gravity.linear)
    R: list[ca.SX] = []
    p: list[ca.SX] = []
    w: list[ca.SX] = []
    v: list[ca.SX] = []
    al: list[ca.SX] = []
    a: list[ca.SX] = []
    f: list[ca.SX] = []
    n: list[ca.SX] = []
    for i in range(nq):
        placement = model.jointPlacements[i + 1]
        Ri = ca.mtimes(ca.SX(placement.rotation), _rot_axis(axes[i], q[i]))
        pi = ca.SX(placement.translation)
        s = ca.SX.zeros(3)
        s[axes[i]] = 1.0
        if parents[i] == 0:
            wp, vp, alp, ap = ca.SX.zeros(3), ca.SX.zeros(3), ca.SX.zeros(3), ca.SX(-g_world)
        else:
            k = parents[i] - 1
            wp, vp, alp, ap = w[k], v[k], al[k], a[k]
        RT = Ri.T
        w_in = ca.mtimes(RT, wp)
        wi = w_in + s * qd[i]
        vi = ca.mtimes(RT, vp + ca.cross(wp, pi))
        ali = ca.mtimes(RT, alp) + s * qdd[i] + ca.cross(w_in, s * qd[i])
        ai = ca.mtimes(RT, ap + ca.cross(alp, pi)) + ca.cross(vi, s * qd[i])
        m: ca.SX | float = masses[i]
        h, Io = firsts[i], rots[i]
        P = m * vi + ca.cross(wi, h)
        L = ca.mtimes(Io, wi) + ca.cross(h, vi)
        fi = m * ai + ca.cross(ali, h) + ca.cross(wi, P)
        ni = ca.mtimes(Io, ali) + ca.cross(h, ai) + ca.cross(wi, L) + ca.cross(vi, P)
        R.append(Ri)
        p.append(pi)
        w.append(wi)
        v.append(vi)
        al.append(ali)
        a.append(ai)
        f.append(fi)
        n.append(ni)

    armature = np.asarray(model.armature, dtype=float)
    tau = [ca.SX(0.0)] * nq
    for i in reversed(range(nq)):
        tau[i] = n[i][axes[i]]
        if armature[i] != 0.0:  # no extra node for an ideal joint (same code, same cache key)
            tau[i] = tau[i] + float(armature[i]) * qdd[i]
        if parents[i] != 0:
            k = parents[i] - 1
            Rf = ca.mtimes(R[i], f[i])
            f[k] = f[k] + Rf
            n[k] = n[k] + ca.mtimes(R[i], n[i]) + ca.cross(p[i], Rf)
    return ca.vertcat(*tau)


def last_joint_jacobian_expression(model: pin.Model, q: ca.SX) -> ca.SX:
    """Geometric Jacobian (6, nq) of the last joint's frame, in world coordinates:
    column i = ``[z_i × (o_n - o_i); z_i]`` with ``z_i``, ``o_i`` joint i's axis and origin.

    Its row space is that of the Jacobian of any point and frame rigidly attached to the last
    link (a change of point or frame is an invertible row transform), which is what
    :func:`flange_projector_expression` needs.

    Raises:
        ConfigError: for a joint type other than revolute RX/RY/RZ, or a branched chain.
    """
    nq = model.nq
    Rs: list[ca.SX] = []
    os_: list[ca.SX] = []
    zs: list[ca.SX] = []
    for i in range(nq):
        j = model.joints[i + 1]
        if j.shortname() not in _AXES:
            raise ConfigError(
                f"symbolic kinematics supports revolute joints only, got {j.shortname()}"
            )
        if model.parents[i + 1] != i:
            raise ConfigError("symbolic kinematics supports serial chains only")
        placement = model.jointPlacements[i + 1]
        R_p = Rs[-1] if Rs else ca.SX.eye(3)
        o_p = os_[-1] if os_ else ca.SX.zeros(3)
        o_i = o_p + ca.mtimes(R_p, ca.SX(placement.translation))
        R_j = ca.mtimes(R_p, ca.SX(placement.rotation))
        axis = _AXES[j.shortname()]
        zs.append(R_j[:, axis])  # the joint rotation leaves its own axis unchanged
        Rs.append(ca.mtimes(R_j, _rot_axis(axis, q[i])))
        os_.append(o_i)
    o_n = os_[-1]
    cols = [ca.vertcat(ca.cross(zs[i], o_n - os_[i]), zs[i]) for i in range(nq)]
    return ca.horzcat(*cols)


def flange_projector_expression(model: pin.Model, q: ca.SX, damping: float = 1e-9) -> ca.SX:
    """``P = Jᵀ (J Jᵀ + damping I)^-1 J`` (nq, nq): the orthogonal projector onto the joint
    torques a wrench at the flange can produce (``range(Jᵀ)``), J the last link's Jacobian.

    Why: a rigid payload's effect on the dynamics is such a wrench, ``tau_p = Jᵀ w`` (its
    inertia ``ΔH = Jᵀ Λ J``), so ``P ΔH P = ΔH`` and ``P tau_p = tau_p`` exactly, while a learned
    residual is free to put inertia in the arm's self-motion (null-space) mode too, where
    the true inertia can be tiny (joints 1 and 3 coaxial at q2 = 0): see
    :class:`cadelac.control.settings.MPCSettings` ``residual_projection``. ``damping`` [m²]
    keeps ``P`` defined at kinematic singularities.
    """
    J = last_joint_jacobian_expression(model, q)
    L = cholesky_sx(ca.mtimes(J, J.T) + damping * ca.SX.eye(6))
    return ca.mtimes(J.T, cholesky_solve_sx(L, J))
