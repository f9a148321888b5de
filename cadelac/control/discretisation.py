"""Explicit RK4 over one control interval with its sensitivities propagated stage by stage.

For ``ẋ = f(x, u, p)`` with ``x = [qd, q]``, ``f = [qdd(q, qd, u, p), qd]`` and ``h = dt / M``
(``M`` integrator steps per interval), one RK4 step is

    k1 = f(x),  k2 = f(x + h/2 k1),  k3 = f(x + h/2 k2),  k4 = f(x + h k3)
    x⁺ = x + h/6 (k1 + 2 k2 + 2 k3 + k4)

and its Jacobian ``G = ∂x⁺/∂(x, u) = [A B]`` follows by the chain rule through the stages
(as acados' ERK does), using the ODE's explicit Jacobian ``J_i = [[Fv, Fq], [I, 0]]``:

    S_i = J_i D_i + [0, Ju_i],  D_1 = [I 0],  D_i = [I 0] + c_i h S_{i-1}
    G = [I 0] + h/6 (S_1 + 2 S_2 + 2 S_3 + S_4)

The structure of ``J`` is used (its lower rows are ``[I 0]``), so each stage costs one
``(nq, 2nq) @ (2nq, 3nq)`` product besides the ODE evaluation. This is the exact derivative
of the discrete map (tested against finite differences), never a symbolic Jacobian of the
whole integrator (an expression graph orders of magnitude larger, which gcc takes minutes
to compile).
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca

from cadelac.errors import ConfigError


def _rk4_with_sensitivities(
    ode: Callable[[ca.MX, ca.MX], tuple[ca.MX, ca.MX, ca.MX, ca.MX]],
    x: ca.MX,
    nq: int,
    nu: int,
    h: float,
    steps: int,
) -> tuple[ca.MX, ca.MX]:
    """``steps`` RK4 steps of size ``h`` from ``x`` and ``G = d x_next / d(x, u)``, with
    ``ode(q, qd) -> (qdd, dqdd_dqd, dqdd_dq, Minv)`` (the input u bound inside ``ode``)."""
    nx = 2 * nq
    eye_xu = ca.MX(ca.horzcat(ca.DM.eye(nx), ca.DM.zeros(nx, nu)))

    def f_and_s(xi: ca.MX, D: ca.MX | None) -> tuple[ca.MX, ca.MX]:
        qd, q = xi[:nq], xi[nq:]
        qdd, Fv, Fq, Minv = ode(q, qd)
        k = ca.vertcat(qdd, qd)
        if D is None:  # D = [I 0]
            top = ca.horzcat(Fv, Fq, Minv)
            bottom = eye_xu[:nq, :]
        else:
            top = ca.mtimes(ca.horzcat(Fv, Fq), D)
            top = top + ca.horzcat(ca.MX.zeros(nq, nx), Minv)
            bottom = D[:nq, :]
        return k, ca.vertcat(top, bottom)

    xk = x
    G: ca.MX | None = None  # d xk / d(x, u) of the steps so far
    for _ in range(steps):
        k1, S1 = f_and_s(xk, None)
        k2, S2 = f_and_s(xk + h / 2 * k1, eye_xu + h / 2 * S1)
        k3, S3 = f_and_s(xk + h / 2 * k2, eye_xu + h / 2 * S2)
        k4, S4 = f_and_s(xk + h * k3, eye_xu + h * S3)
        x_next = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Gs = eye_xu + h / 6 * (S1 + 2 * S2 + 2 * S3 + S4)  # w.r.t. (xk, u)
        if G is None:
            G = Gs
        else:
            # chain: d x+/d(x,u) = Gx dxk/d(x,u) + Gu [0 I]
            G = ca.mtimes(Gs[:, :nx], G) + ca.horzcat(ca.MX.zeros(nx, nx), Gs[:, nx:])
        xk = x_next
    assert G is not None
    return xk, G


def _check(dt: float, steps: int) -> None:
    if not dt > 0 or steps < 1:
        raise ConfigError(f"need dt > 0 and steps >= 1, got dt={dt}, steps={steps}")


def rk4_stage_function(
    ode_jacobian: ca.Function,
    dt: float,
    steps: int = 1,
    frozen: tuple[ca.Function, ca.Function] | None = None,
) -> ca.Function:
    """``F(x, u, p[, theta]) -> (x_next, A, B)`` for one interval of ``dt`` [s] with ``steps``
    RK4 steps (``theta``: the residual's weights, when the ODE takes them as a 5th input).

    Args:
        ode_jacobian: ``(q, qd, u, p[, theta]) -> (qdd, dqdd_dqd, dqdd_dq, Minv)``.
        dt: interval length [s].
        steps: RK4 steps per interval (>= 1).
        frozen: ``(residual_jacobian, ode_frozen)``: evaluate the residual's Jacobian once
            per interval, at its start, and reuse it at every RK4 point (inexact
            sensitivities, exact values: the RTI fixed point stays dynamically feasible).
    """
    _check(dt, steps)
    nq = ode_jacobian.size1_in(0)
    nx, nu = 2 * nq, nq
    n_p = ode_jacobian.size1_in(3)
    x = ca.MX.sym("x", nx)
    u = ca.MX.sym("u", nu)
    p = ca.MX.sym("p", n_p)
    th = [ca.MX.sym("theta", ode_jacobian.size1_in(4))] if ode_jacobian.n_in() > 4 else []
    if frozen is None:
        xk, G = _rk4_with_sensitivities(
            lambda q, qd: tuple(ode_jacobian(q, qd, u, p, *th)),  # type: ignore[arg-type,return-value]
            x,
            nq,
            nu,
            dt / steps,
            steps,
        )
    else:
        J_res = frozen[0](x[nq:], x[:nq], u, p, *th)
        given = rk4_stage_given_jacobian(frozen[1], dt, steps)
        xk, A, B = given(x, u, J_res, p, *th)
        G = ca.horzcat(A, B)
    return ca.Function(
        "rk4_stage",
        [x, u, p, *th],
        [xk, G[:, :nx], G[:, nx:]],
        ["x", "u", "p", *(["theta"] if th else [])],
        ["x_next", "A", "B"],
    )


def rk4_stage_given_jacobian(ode_frozen: ca.Function, dt: float, steps: int = 1) -> ca.Function:
    """``F(x, u, J_res, p[, theta]) -> (x_next, A, B)``: one interval like
    :func:`rk4_stage_function`, with the residual's Jacobian ``J_res = ∂tau~/∂(q, qd)``
    (nq, 2 nq) supplied and used at every RK4 point (the values stay exact).

    Args:
        ode_frozen: ``(q, qd, u, p, J_res[, theta]) -> (qdd, dqdd_dqd, dqdd_dq, Minv)``.
    """
    _check(dt, steps)
    nq = ode_frozen.size1_in(0)
    nx, nu = 2 * nq, nq
    x = ca.MX.sym("x", nx)
    u = ca.MX.sym("u", nu)
    p = ca.MX.sym("p", ode_frozen.size1_in(3))
    J = ca.MX.sym("J_res", nq, 2 * nq)
    th = [ca.MX.sym("theta", ode_frozen.size1_in(5))] if ode_frozen.n_in() > 5 else []
    xk, G = _rk4_with_sensitivities(
        lambda q, qd: tuple(ode_frozen(q, qd, u, p, J, *th)),  # type: ignore[arg-type,return-value]
        x,
        nq,
        nu,
        dt / steps,
        steps,
    )
    return ca.Function(
        "rk4_stage_given_jacobian",
        [x, u, J, p, *th],
        [xk, G[:, :nx], G[:, nx:]],
        ["x", "u", "J_res", "p", *(["theta"] if th else [])],
        ["x_next", "A", "B"],
    )
