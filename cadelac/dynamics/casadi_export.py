"""CasADi export of a trained residual DeLaN, for the MPC (no libtorch at control time).

The networks are rebuilt from their weights as CasADi SX expressions, so the functions can
be evaluated, differentiated and code-generated to C:

    H_res(q, z) -> H            H~ = L L^T                                      [kg·m²]
    g_res(q, z) -> g            g~ = gradient(V~, q)                            [N·m]
    c_res(q, qd, z) -> c        c~ = jtimes(H~ qd, q, qd) - gradient(qd^T H~ qd / 2, q)
    tau_res(q, qd, qdd, z) -> tau      tau_res = H~ qdd + c~ + g~               [N·m]

``jtimes`` gives ``(dH~/dq · qd) qd = dH~/dt qd`` as one forward sweep, which keeps c~ much
smaller than a full ``jacobian`` (DESIGN.md). The history encoder is *not* exported: the MPC
receives z as a parameter, computed once per iteration by
:class:`cadelac.dynamics.runtime.ContextEncoderRuntime`.

The raw weights are also available as plain numpy (:class:`DeLaNWeights`) for other code
generators. One source of truth: the torch model defines the mapping and the tests check
this module against it (values and Jacobians).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from cadelac.dynamics.delan import ResidualDeLaN, tril_layout
from cadelac.dynamics.mlp import JacobianMLP
from cadelac.dynamics.model import ContextualDeLaN
from cadelac.errors import ConfigError


@dataclass(frozen=True)
class MLPWeights:
    """Dense layers ``h_{l+1} = σ(W_l h_l + b_l)`` (no σ on the last), as float64 numpy.

    Attributes:
        weights: ``W_l`` of shapes (out_l, in_l); the first takes ``[cos q, sin q, z]``.
        biases: ``b_l`` of shapes (out_l,).
        activation: ``"tanh"`` or ``"softplus"``.
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str


@dataclass(frozen=True)
class DeLaNWeights:
    """Everything needed to evaluate the residual DeLaN without torch.

    Attributes:
        nq, nz: joints and context size.
        eps: Cholesky diagonal offset.
        potential_scale: gain ``s_V`` on the potential network output [J].
        inertia: MLP giving the nq diagonal entries of L (before softplus + eps), then the
            strictly lower entries in the row-major order of ``tril_rows``/``tril_cols``.
        potential: MLP giving the scalar v (V~ = s_V v).
        tril_rows, tril_cols: positions in L of the inertia MLP's outputs, shapes (nL,).
    """

    nq: int
    nz: int
    eps: float
    potential_scale: float
    inertia: MLPWeights
    potential: MLPWeights
    tril_rows: np.ndarray
    tril_cols: np.ndarray

    @classmethod
    def from_model(cls, model: ContextualDeLaN | ResidualDeLaN) -> DeLaNWeights:
        delan = model.delan if isinstance(model, ContextualDeLaN) else model

        def mlp(net: JacobianMLP) -> MLPWeights:
            layers = net.linears
            return MLPWeights(
                tuple(layer.weight.detach().cpu().double().numpy().copy() for layer in layers),
                tuple(layer.bias.detach().cpu().double().numpy().copy() for layer in layers),
                net.activation,
            )

        rows, cols = tril_layout(delan.nq)
        return cls(
            nq=delan.nq,
            nz=delan.nz,
            eps=delan.eps,
            potential_scale=float(delan.potential_scale),
            inertia=mlp(delan.inertia_net),
            potential=mlp(delan.potential_net),
            tril_rows=rows.numpy(),
            tril_cols=cols.numpy(),
        )


def _activation(a: ca.SX, name: str) -> ca.SX:
    if name == "tanh":
        return ca.tanh(a)
    if name == "softplus":
        return _softplus(a)
    raise ConfigError(f"unknown activation {name!r}")


def _softplus(a: ca.SX) -> ca.SX:
    # log(1 + e^a) without overflow for large a.
    return ca.fmax(a, 0) + ca.log1p(ca.exp(-ca.fabs(a)))


def mlp_sx(w: MLPWeights, q: ca.SX, z: ca.SX) -> ca.SX:
    """The MLP on ``[cos q, sin q, z]`` as an SX column."""
    h = ca.vertcat(ca.cos(q), ca.sin(q), z)
    n = len(w.weights)
    for i, (W, b) in enumerate(zip(w.weights, w.biases, strict=True)):
        h = ca.mtimes(ca.DM(W), h) + ca.DM(b)
        if i < n - 1:
            h = _activation(h, w.activation)
    return h


def cholesky_factor_sx(w: DeLaNWeights, q: ca.SX, z: ca.SX) -> ca.SX:
    """``L(q, z)`` (nq, nq), lower triangular with diagonal softplus(·) + eps."""
    raw = mlp_sx(w.inertia, q, z)
    L = ca.SX.zeros(w.nq, w.nq)
    for k, (i, j) in enumerate(zip(w.tril_rows.tolist(), w.tril_cols.tolist(), strict=True)):
        L[i, j] = _softplus(raw[k]) + w.eps if k < w.nq else raw[k]
    return L


def residual_terms_sx(w: DeLaNWeights, q: ca.SX, qd: ca.SX, z: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``(H~, c~, g~)`` as SX for symbolic q (nq,), qd (nq,), z (nz,); embed them inline in an
    MPC's own expression graph when a separate Function call is not wanted."""
    L = cholesky_factor_sx(w, q, z)
    H = ca.mtimes(L, L.T)
    V = w.potential_scale * mlp_sx(w.potential, q, z)[0]
    g = ca.gradient(V, q)
    Hqd = ca.mtimes(H, qd)
    c = ca.jtimes(Hqd, q, qd) - ca.gradient(0.5 * ca.dot(qd, Hqd), q)
    return H, c, g


@dataclass(frozen=True)
class ResidualCasadi:
    """CasADi functions of the learned residual (SX, code-generatable), named I/O:

    * ``H_res(q, z) -> H``          (nq, nq) [kg·m²]
    * ``c_res(q, qd, z) -> c``      (nq,) [N·m]
    * ``g_res(q, z) -> g``          (nq,) [N·m]
    * ``tau_res(q, qd, qdd, z) -> tau``  (nq,) [N·m]
    """

    H_res: ca.Function
    c_res: ca.Function
    g_res: ca.Function
    tau_res: ca.Function
    weights: DeLaNWeights

    @property
    def nq(self) -> int:
        return self.weights.nq

    @property
    def nz(self) -> int:
        return self.weights.nz

    def functions(self) -> tuple[ca.Function, ...]:
        """All four functions (e.g. to add to one ``ca.CodeGenerator``)."""
        return (self.H_res, self.c_res, self.g_res, self.tau_res)


def export_residual(
    model: ContextualDeLaN | ResidualDeLaN | DeLaNWeights, prefix: str = ""
) -> ResidualCasadi:
    """Build the CasADi functions of a (trained) residual DeLaN.

    Args:
        model: the torch model (context-aware or bare DeLaN) or its extracted weights.
        prefix: prepended to the function names (``prefix + "tau_res"``), to keep generated
            C symbols of several models apart.
    """
    w = model if isinstance(model, DeLaNWeights) else DeLaNWeights.from_model(model)
    q, qd, qdd = (ca.SX.sym(n, w.nq) for n in ("q", "qd", "qdd"))
    z = ca.SX.sym("z", w.nz)
    H, c, g = residual_terms_sx(w, q, qd, z)
    tau = ca.mtimes(H, qdd) + c + g
    return ResidualCasadi(
        H_res=ca.Function(prefix + "H_res", [q, z], [H], ["q", "z"], ["H"]),
        c_res=ca.Function(prefix + "c_res", [q, qd, z], [c], ["q", "qd", "z"], ["c"]),
        g_res=ca.Function(prefix + "g_res", [q, z], [g], ["q", "z"], ["g"]),
        tau_res=ca.Function(
            prefix + "tau_res", [q, qd, qdd, z], [tau], ["q", "qd", "qdd", "z"], ["tau"]
        ),
        weights=w,
    )
