"""The CasADi expression against the Lagrangian it stands for, computed independently:
``H~`` symmetric positive definite with ``diag L >= eps``, ``g~ = ∇V~``, and ``c~`` equal to
the Christoffel form ``C~ qd`` from the full ``dH~/dq`` (no torch)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from delan_test_support import weights

from cadelac.delan import cholesky_factor_sx, mlp_sx, residual_terms_sx


@pytest.mark.parametrize("act", ["tanh", "softplus"])
def test_terms_follow_from_the_lagrangian(act: str) -> None:
    w = weights(3, act)
    nq = w.nq
    q, qd, z = ca.SX.sym("q", nq), ca.SX.sym("qd", nq), ca.SX.sym("z", w.nz)
    H, c, g = residual_terms_sx(w, q, qd, z)
    L = cholesky_factor_sx(w, q, z)
    V = w.potential_scale * mlp_sx(w.potential, q, z)[0]
    dH = [ca.jacobian(H[:, j], q) for j in range(nq)]  # dH[j][i, k] = dH_ij/dq_k
    C = ca.SX.zeros(nq, nq)
    for i in range(nq):
        for j in range(nq):
            for k in range(nq):
                C[i, j] += 0.5 * (dH[j][i, k] + dH[k][i, j] - dH[j][k, i]) * qd[k]
    f = ca.Function("f", [q, qd, z], [H, c, g, L, ca.mtimes(C, qd), ca.gradient(V, q)])
    rng = np.random.default_rng(4)
    for _ in range(3):
        Hv, cv, gv, Lv, Cqd, dV = (
            np.array(v) for v in f(rng.uniform(-2, 2, nq), rng.normal(size=nq), rng.normal(size=2))
        )
        np.testing.assert_allclose(Hv, Hv.T, atol=1e-14)
        np.testing.assert_allclose(Hv, Lv @ Lv.T, atol=1e-12)
        assert np.all(np.diag(Lv) >= w.eps) and np.allclose(Lv, np.tril(Lv))
        assert np.linalg.eigvalsh(Hv).min() > 0
        np.testing.assert_allclose(cv, Cqd, atol=1e-10 * max(1.0, np.abs(Cqd).max()))
        np.testing.assert_allclose(gv, dV, atol=1e-12)
