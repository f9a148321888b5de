"""Dense linear algebra on small CasADi SX matrices, written out so that it stays small.

A generic symbolic ``solve`` (or ``inv``) of an (n, n) SX matrix blows the expression up,
and differentiating through it far more; a Cholesky
factor written as loops and forward/back substitution on it keep every entry a short
expression that CasADi shares between the solves. Used by the MPC's ODE
(:mod:`cadelac.control.arm_ode`) and the flange projector
(:mod:`cadelac.control.symbolic_rnea`).
"""

from __future__ import annotations

import casadi as ca


def cholesky_sx(M: ca.SX) -> ca.SX:
    """Lower Cholesky factor ``L`` (``M = L Lᵀ``) of a symmetric positive definite SX matrix
    (n, n)."""
    n = M.size1()
    L = ca.SX.zeros(n, n)
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s = s - L[j, k] * L[j, k]
        L[j, j] = ca.sqrt(s)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return L


def cholesky_solve_sx(L: ca.SX, B: ca.SX) -> ca.SX:
    """``X = (L Lᵀ)^-1 B`` by forward and back substitution, B of shape (n, m)."""
    n, m = B.size1(), B.size2()
    Y = ca.SX.zeros(n, m)
    for i in range(n):
        s = B[i, :]
        for k in range(i):
            s = s - L[i, k] * Y[k, :]
        Y[i, :] = s / L[i, i]
    X = ca.SX.zeros(n, m)
    for i in reversed(range(n)):
        s = Y[i, :]
        for k in range(i + 1, n):
            s = s - L[k, i] * X[k, :]
        X[i, :] = s / L[i, i]
    return X
