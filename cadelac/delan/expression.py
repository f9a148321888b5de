"""The residual DeLaN as CasADi SX: the one symbolic definition of ``(H~, c~, g~)``.

With ``x = [cos q, sin q, z]`` and the two MLPs of the weights (:mod:`cadelac.delan.weights`):

    raw = MLP_L(x),   L_ii = softplus(raw_i) + eps,   L_ij = raw_k (strictly lower)
    H~(q, z)     = L Lᵀ                                                   [kg·m²]
    g~(q, z)     = ∇_q V~,   V~ = s_V MLP_V(x)                            [N·m]
    c~(q, qd, z) = jtimes(H~ qd, q, qd) - ∇_q (qdᵀ H~ qd / 2)             [N·m]
    d~(qd)       = b ⊙ qd + f ⊙ tanh(qd / v_s)   (with friction, else 0)  [N·m]
    tau~         = H~ qdd + c~ + g~ + d~                                  [N·m]

(entry positions in L: :mod:`cadelac.delan.layout`; the friction term:
:mod:`cadelac.delan.friction`). ``jtimes`` gives ``(dH~/dq · qd) qd =
dH~/dt qd`` as one forward sweep, which keeps c~ much smaller than a full ``jacobian``. The
weights enter either as constants (:func:`residual_terms_sx`) or as the symbolic vector
``theta`` (:func:`residual_terms_parametric_sx`); both build the same graph through
:func:`terms_expr`. The torch model (:class:`cadelac.dynamics.delan.ResidualDeLaN`) and the
C kernel (:mod:`cadelac.codegen.delan_kernel`) are tested against this.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from cadelac.delan.architecture import DeLaNArchitecture
from cadelac.delan.friction import friction_expr
from cadelac.delan.layout import tril_layout
from cadelac.delan.weights import DeLaNWeights, MLPWeights
from cadelac.errors import ConfigError

#: An MLP's dense layers ``[(W_l, b_l), ...]``, as numbers (DM) or symbols (SX).
Layers = Sequence[tuple[ca.SX | ca.DM, ca.SX | ca.DM]]


def softplus(a: ca.SX) -> ca.SX:
    """``log(1 + e^a)`` written so that it does not overflow for large ``a``."""
    return ca.fmax(a, 0) + ca.log1p(ca.exp(-ca.fabs(a)))


def activation(a: ca.SX, name: str) -> ca.SX:
    """The hidden activation ``name`` (``"tanh"`` or ``"softplus"``) applied elementwise.

    Raises:
        ConfigError: for another name.
    """
    if name == "tanh":
        return ca.tanh(a)
    if name == "softplus":
        return softplus(a)
    raise ConfigError(f"unknown activation {name!r}")


def mlp_expr(layers: Layers, act: str, q: ca.SX, z: ca.SX) -> ca.SX:
    """The MLP on ``[cos q, sin q, z]`` (hidden activation ``act``, linear output)."""
    h = ca.vertcat(ca.cos(q), ca.sin(q), z)
    n = len(layers)
    for i, (W, b) in enumerate(layers):
        h = ca.mtimes(W, h) + b
        if i < n - 1:
            h = activation(h, act)
    return h


def cholesky_factor_expr(raw: ca.SX, nq: int, eps: float) -> ca.SX:
    """L (nq, nq) from the inertia MLP's output ``raw`` (nL,): diagonal ``softplus + eps``."""
    rows, cols = (t.tolist() for t in tril_layout(nq))
    L = ca.SX.zeros(nq, nq)
    for k, (i, j) in enumerate(zip(rows, cols, strict=True)):
        L[i, j] = softplus(raw[k]) + eps if k < nq else raw[k]
    return L


def terms_expr(
    nq: int,
    eps: float,
    inertia: tuple[Layers, str],
    potential: tuple[Layers, str],
    potential_scale: float | ca.SX,
    q: ca.SX,
    qd: ca.SX,
    z: ca.SX,
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``(H~, c~, g~)`` of the module docstring from the layers of both MLPs."""
    L = cholesky_factor_expr(mlp_expr(*inertia, q, z), nq, eps)
    H = ca.mtimes(L, L.T)
    V = potential_scale * mlp_expr(*potential, q, z)[0]
    g = ca.gradient(V, q)
    Hqd = ca.mtimes(H, qd)
    c = ca.jtimes(Hqd, q, qd) - ca.gradient(0.5 * ca.dot(qd, Hqd), q)
    return H, c, g


def inverse_dynamics_expr(H: ca.SX, c: ca.SX, g: ca.SX, d: ca.SX, qdd: ca.SX) -> ca.SX:
    """``tau~ = H~ qdd + c~ + g~ + d~`` [N·m]."""
    return ca.mtimes(H, qdd) + c + g + d


def constant_layers(m: MLPWeights) -> Layers:
    """The layers of ``m`` as CasADi constants."""
    return [(ca.DM(W), ca.DM(b)) for W, b in zip(m.weights, m.biases, strict=True)]


def theta_layers(arch: DeLaNArchitecture, theta: ca.SX) -> tuple[Layers, Layers, ca.SX]:
    """Both MLPs' layers and ``potential_scale`` as slices of the symbolic weights ``theta``
    (layout :class:`~cadelac.delan.architecture.DeLaNArchitecture`)."""
    k = 0
    nets: list[Layers] = []
    for a in (arch.inertia, arch.potential):
        layers = []
        for n_in, n_out in zip(a.widths[:-1], a.widths[1:], strict=True):
            W = ca.reshape(theta[k : k + n_in * n_out], n_out, n_in)
            k += n_in * n_out
            layers.append((W, theta[k : k + n_out]))
            k += n_out
        nets.append(layers)
    return nets[0], nets[1], theta[k]


def residual_friction_sx(w: DeLaNWeights, qd: ca.SX) -> ca.SX:
    """The friction term ``d~(qd)`` (nq,) of ``w``, its gains constants (zero without one)."""
    if w.friction_viscous is None or w.friction_coulomb is None:
        return ca.SX.zeros(w.nq, 1)
    b, f = ca.DM(w.friction_viscous), ca.DM(w.friction_coulomb)
    return friction_expr(b, f, w.friction_velocity, qd)


def residual_friction_parametric_sx(arch: DeLaNArchitecture, theta: ca.SX, qd: ca.SX) -> ca.SX:
    """Like :func:`residual_friction_sx`, its gains the last ``2 nq`` entries of ``theta``."""
    if not arch.has_friction:
        return ca.SX.zeros(arch.nq, 1)
    k, nq = arch.n_theta - arch.n_friction, arch.nq
    return friction_expr(theta[k : k + nq], theta[k + nq : k + 2 * nq], arch.friction_velocity, qd)


def mlp_sx(w: MLPWeights, q: ca.SX, z: ca.SX) -> ca.SX:
    """The MLP ``w`` on ``[cos q, sin q, z]`` as an SX column."""
    return mlp_expr(constant_layers(w), w.activation, q, z)


def cholesky_factor_sx(w: DeLaNWeights, q: ca.SX, z: ca.SX) -> ca.SX:
    """``L(q, z)`` (nq, nq), lower triangular with diagonal softplus(·) + eps."""
    return cholesky_factor_expr(mlp_sx(w.inertia, q, z), w.nq, w.eps)


def residual_terms_sx(w: DeLaNWeights, q: ca.SX, qd: ca.SX, z: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``(H~, c~, g~)`` as SX for symbolic q (nq,), qd (nq,), z (nz,), the weights constants;
    embed them inline in an MPC's own expression graph when a separate Function call is not
    wanted."""
    return terms_expr(
        w.nq,
        w.eps,
        (constant_layers(w.inertia), w.inertia.activation),
        (constant_layers(w.potential), w.potential.activation),
        w.potential_scale,
        q,
        qd,
        z,
    )


def residual_terms_parametric_sx(
    arch: DeLaNArchitecture, theta: ca.SX, q: ca.SX, qd: ca.SX, z: ca.SX
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Like :func:`residual_terms_sx` with the weights the symbolic vector ``theta``
    (``arch.n_theta``, layout :meth:`DeLaNWeights.flat`) instead of constants.

    Raises:
        ConfigError: when ``theta`` does not have ``arch.n_theta`` entries.
    """
    if theta.numel() != arch.n_theta:
        raise ConfigError(f"theta has {theta.numel()} entries, the architecture {arch.n_theta}")
    inertia, potential, scale = theta_layers(arch, theta)
    return terms_expr(
        arch.nq,
        arch.eps,
        (inertia, arch.inertia.activation),
        (potential, arch.potential.activation),
        scale,
        q,
        qd,
        z,
    )
