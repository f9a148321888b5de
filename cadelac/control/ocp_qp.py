"""The structured QP of one real-time iteration and its HPIPM solver.

Decision variables (the step ``Δw`` around the linearisation point), ordered as HPIPM's
OCP QP wants them with the initial state eliminated (``nx_0 = 0``, it is fixed to the
measurement): ``Δu_0, Δx_1, Δu_1, Δx_2, …, Δu_{N-1}, Δx_N``. Constraints:

    A_k Δx_k + B_k Δu_k - Δx_{k+1} = x_{k+1} - F(x_k, u_k)      k = 0 … N-1 (no A_0 term)
    τ_min - u_k <= Δu_k <= τ_max - u_k

Cost (Gauss–Newton = exact for this linear least-squares cost, so the Hessian is constant):

    ½ Σ_{k=1..N} ||x_k + Δx_k - x_ref,k||²_Q + ½ Σ_{k=0..N-1} ||u_k + Δu_k - u_ref,k||²_R

HPIPM is called through ``casadi.conic('hpipm')`` *directly* (wrapped in an MX Function it
can segfault) and through its zero-copy ``buffer()``, because converting a 3500-entry
Jacobian numpy → DM costs about as much as the QP solve itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from cadelac.errors import ConfigError


@dataclass(frozen=True)
class OcpQpLayout:
    """Index maps of the OCP QP for ``N`` stages, ``nx`` states, ``nu`` inputs."""

    N: int
    nx: int
    nu: int

    def __post_init__(self) -> None:
        if self.N < 1 or self.nx < 1 or self.nu < 1:
            raise ConfigError(f"invalid OCP sizes N={self.N}, nx={self.nx}, nu={self.nu}")

    @property
    def n_var(self) -> int:
        return self.N * (self.nx + self.nu)

    @property
    def n_con(self) -> int:
        return self.N * self.nx

    def u_offset(self, k: int) -> int:
        """Column of ``Δu_k`` (k = 0 … N-1)."""
        return k * (self.nx + self.nu)

    def x_offset(self, k: int) -> int:
        """Column of ``Δx_k`` (k = 1 … N)."""
        return (k - 1) * (self.nx + self.nu) + self.nu

    def u_index(self) -> np.ndarray:
        """(N, nu) column indices of every ``Δu_k``."""
        return np.array([np.arange(self.nu) + self.u_offset(k) for k in range(self.N)])

    def x_index(self) -> np.ndarray:
        """(N, nx) column indices of ``Δx_1 … Δx_N``."""
        return np.array([np.arange(self.nx) + self.x_offset(k) for k in range(1, self.N + 1)])

    def constraint_structure(self) -> tuple[ca.Sparsity, np.ndarray]:
        """Sparsity of the equality-constraint matrix and, for each of its nonzeros (CCS
        order), the index into ``[vec(A_1..A_{N-1}) ; vec(B_0..B_{N-1}) ; -1]``, where
        ``vec(A_all)`` is the column-major vectorisation of the horizontally stacked
        (nx, nx N) matrix of all stage Jacobians (``A_0``'s block included but unused).
        """
        N, nx, nu = self.N, self.nx, self.nu
        rows: list[int] = []
        cols: list[int] = []
        src: list[int] = []
        n_a = nx * nx * N
        n_b = nx * nu * N
        minus_one = n_a + n_b
        for k in range(N):
            r0 = k * nx
            if k > 0:
                for j in range(nx):
                    for i in range(nx):
                        rows.append(r0 + i)
                        cols.append(self.x_offset(k) + j)
                        src.append((k * nx + j) * nx + i)
            for j in range(nu):
                for i in range(nx):
                    rows.append(r0 + i)
                    cols.append(self.u_offset(k) + j)
                    src.append(n_a + (k * nu + j) * nx + i)
            for i in range(nx):
                rows.append(r0 + i)
                cols.append(self.x_offset(k + 1) + i)
                src.append(minus_one)
        order = np.lexsort((np.asarray(rows), np.asarray(cols)))
        sp = ca.Sparsity.triplet(self.n_con, self.n_var, rows, cols)
        return sp, np.asarray(src)[order]

    def hessian_diagonal(self, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Diagonal of the (constant) QP Hessian for diagonal weights Q (nx,), R (nu,)."""
        d = np.empty(self.n_var)
        for k in range(self.N):
            d[self.u_offset(k) : self.u_offset(k) + self.nu] = R
            d[self.x_offset(k + 1) : self.x_offset(k + 1) + self.nx] = Q
        return d


class HpipmSolver:
    """HPIPM on the OCP QP. The Hessian (constant, diagonal) is converted once; the other
    data arrive as CasADi matrices straight from the compiled preparation function.

    (``Function.buffer()`` zero-copy evaluation returned stale solutions for this conic in
    CasADi 3.8.2 after the first call, so the regular call path is used.)
    """

    def __init__(
        self,
        layout: OcpQpLayout,
        hessian_diagonal: np.ndarray,
        mode: str = "speed",
        max_iter: int = 50,
        tol: float | None = None,
    ) -> None:
        self.layout = layout
        sp_a, self.a_source = layout.constraint_structure()
        sp_h = ca.Sparsity.diag(layout.n_var)
        N = layout.N
        opts: dict[str, Any] = {
            "N": N,
            "nx": [0] + [layout.nx] * N,
            "nu": [layout.nu] * N + [0],
            "ng": [0] * (N + 1),
            "error_on_fail": False,
            # CasADi hands HPIPM every bound, infinite ones replaced by `inf`; at the default
            # 1e8 the complementarity residual of those dummy bounds never reaches the
            # tolerance on this cost scale (max iterations hit at the right solution), at
            # 1e6 it converges in 3 iterations. |Δx| < 1e6 is no restriction.
            "inf": 1e6,
            "hpipm": {"mode": mode, "iter_max": int(max_iter)},
        }
        if tol is not None:  # else the mode's defaults
            opts["hpipm"].update({f"res_{k}_max": tol for k in "gbdm"})
        self.solver = ca.conic("ocp_qp", "hpipm", {"h": sp_h, "a": sp_a}, opts)
        self.a_sparsity = sp_a
        self.h_sparsity = sp_h
        self.h = ca.DM(sp_h, np.asarray(hessian_diagonal, dtype=float))
        self._empty = ca.DM()

    def solve(
        self, g: ca.DM, a: ca.DM, lba: ca.DM, lbx: ca.DM, ubx: ca.DM
    ) -> tuple[bool, int, np.ndarray]:
        """Solve; returns (success, interior-point iterations, primal step (n_var,))."""
        e = self._empty
        try:
            res = self.solver.call([self.h, g, a, lba, lba, lbx, ubx, e, e, e, e, e])
        except RuntimeError:  # CasADi's own checks (e.g. lbx > ubx) raise
            return False, -1, np.full(self.layout.n_var, np.nan)
        stats = self.solver.stats()
        x = res[0].full().ravel()
        return bool(stats.get("success", False)), int(stats.get("iter_count", -1)), x
