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

Weights as a runtime input: :func:`export_parametric_residual` builds the same four
functions with one more input ``theta`` (the flattened weights, :meth:`DeLaNWeights.flat`),
so their code depends on the *architecture* only (:class:`DeLaNArchitecture`: nq, nz, layer
widths, activations, eps) and one compiled library serves every trained model of that
architecture; the MPC caches it by the architecture and passes ``theta`` as data.

The raw weights are also available as plain numpy (:class:`DeLaNWeights`) for other code
generators. One source of truth: the torch model defines the mapping and the tests check
this module against it (values and Jacobians).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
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
class MLPArchitecture:
    """Layer widths ``(n_in, hidden..., n_out)`` and the hidden activation of one MLP."""

    widths: tuple[int, ...]
    activation: str

    @property
    def n_params(self) -> int:
        """Weights and biases of all layers."""
        w = self.widths
        return sum(w[i + 1] * (w[i] + 1) for i in range(len(w) - 1))


@dataclass(frozen=True)
class DeLaNArchitecture:
    """What the generated code of a residual DeLaN depends on when its weights are inputs.

    ``theta`` (size :attr:`n_theta`) is laid out as: the inertia MLP's layers, each ``W_l``
    column-major (CasADi's ``reshape`` order) followed by ``b_l``, then the potential MLP's
    layers the same way, then ``potential_scale`` (see :meth:`DeLaNWeights.flat`).
    """

    nq: int
    nz: int
    eps: float
    inertia: MLPArchitecture
    potential: MLPArchitecture

    @property
    def n_theta(self) -> int:
        return self.inertia.n_params + self.potential.n_params + 1

    def key(self) -> str:
        """A stable text identifying the architecture (part of the MPC's cache key)."""
        return (
            f"delan/1 nq={self.nq} nz={self.nz} eps={self.eps!r} "
            f"inertia={list(self.inertia.widths)}:{self.inertia.activation} "
            f"potential={list(self.potential.widths)}:{self.potential.activation}"
        )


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

    @property
    def architecture(self) -> DeLaNArchitecture:
        def arch(m: MLPWeights) -> MLPArchitecture:
            widths = (m.weights[0].shape[1], *(W.shape[0] for W in m.weights))
            return MLPArchitecture(tuple(int(v) for v in widths), m.activation)

        return DeLaNArchitecture(
            self.nq, self.nz, float(self.eps), arch(self.inertia), arch(self.potential)
        )

    def flat(self) -> np.ndarray:
        """The weights as one float64 vector ``theta`` (layout: :class:`DeLaNArchitecture`)."""
        parts: list[np.ndarray] = []
        for m in (self.inertia, self.potential):
            for W, b in zip(m.weights, m.biases, strict=True):
                parts += [np.asarray(W, dtype=float).ravel(order="F"), np.asarray(b, float)]
        parts.append(np.array([self.potential_scale], dtype=float))
        return np.concatenate(parts)

    @classmethod
    def from_flat(cls, arch: DeLaNArchitecture, theta: np.ndarray) -> DeLaNWeights:
        """Inverse of :meth:`flat`.

        Raises:
            ConfigError: when ``theta`` does not have ``arch.n_theta`` finite entries.
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.shape != (arch.n_theta,) or not np.isfinite(theta).all():
            raise ConfigError(f"theta must be {arch.n_theta} finite numbers, got {theta.shape}")
        k = 0

        def mlp(a: MLPArchitecture) -> MLPWeights:
            nonlocal k
            Ws, bs = [], []
            for n_in, n_out in zip(a.widths[:-1], a.widths[1:], strict=True):
                Ws.append(theta[k : k + n_in * n_out].reshape((n_out, n_in), order="F").copy())
                k += n_in * n_out
                bs.append(theta[k : k + n_out].copy())
                k += n_out
            return MLPWeights(tuple(Ws), tuple(bs), a.activation)

        inertia, potential = mlp(arch.inertia), mlp(arch.potential)
        rows, cols = tril_layout(arch.nq)
        return cls(
            nq=arch.nq,
            nz=arch.nz,
            eps=arch.eps,
            potential_scale=float(theta[k]),
            inertia=inertia,
            potential=potential,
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


Layers = Sequence[tuple[ca.SX | ca.DM, ca.SX | ca.DM]]


def _mlp_expr(layers: Layers, activation: str, q: ca.SX, z: ca.SX) -> ca.SX:
    h = ca.vertcat(ca.cos(q), ca.sin(q), z)
    n = len(layers)
    for i, (W, b) in enumerate(layers):
        h = ca.mtimes(W, h) + b
        if i < n - 1:
            h = _activation(h, activation)
    return h


def _terms_expr(
    nq: int,
    eps: float,
    inertia: tuple[Layers, str],
    potential: tuple[Layers, str],
    potential_scale: float | ca.SX,
    q: ca.SX,
    qd: ca.SX,
    z: ca.SX,
) -> tuple[ca.SX, ca.SX, ca.SX]:
    raw = _mlp_expr(*inertia, q, z)
    rows, cols = (t.tolist() for t in tril_layout(nq))
    L = ca.SX.zeros(nq, nq)
    for k, (i, j) in enumerate(zip(rows, cols, strict=True)):
        L[i, j] = _softplus(raw[k]) + eps if k < nq else raw[k]
    H = ca.mtimes(L, L.T)
    V = potential_scale * _mlp_expr(*potential, q, z)[0]
    g = ca.gradient(V, q)
    Hqd = ca.mtimes(H, qd)
    c = ca.jtimes(Hqd, q, qd) - ca.gradient(0.5 * ca.dot(qd, Hqd), q)
    return H, c, g


def _constant_layers(m: MLPWeights) -> Layers:
    return [(ca.DM(W), ca.DM(b)) for W, b in zip(m.weights, m.biases, strict=True)]


def mlp_sx(w: MLPWeights, q: ca.SX, z: ca.SX) -> ca.SX:
    """The MLP on ``[cos q, sin q, z]`` as an SX column."""
    return _mlp_expr(_constant_layers(w), w.activation, q, z)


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
    return _terms_expr(
        w.nq,
        w.eps,
        (_constant_layers(w.inertia), w.inertia.activation),
        (_constant_layers(w.potential), w.potential.activation),
        w.potential_scale,
        q,
        qd,
        z,
    )


def _theta_layers(arch: DeLaNArchitecture, theta: ca.SX) -> tuple[Layers, Layers, ca.SX]:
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


def residual_terms_parametric_sx(
    arch: DeLaNArchitecture, theta: ca.SX, q: ca.SX, qd: ca.SX, z: ca.SX
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Like :func:`residual_terms_sx` with the weights the symbolic vector ``theta``
    (``arch.n_theta``, layout :meth:`DeLaNWeights.flat`) instead of constants."""
    if theta.numel() != arch.n_theta:
        raise ConfigError(f"theta has {theta.numel()} entries, the architecture {arch.n_theta}")
    inertia, potential, scale = _theta_layers(arch, theta)
    return _terms_expr(
        arch.nq,
        arch.eps,
        (inertia, arch.inertia.activation),
        (potential, arch.potential.activation),
        scale,
        q,
        qd,
        z,
    )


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

    def parametric(self) -> ParametricResidualCasadi:
        """The same model with its weights as a runtime input (same function-name prefix)."""
        prefix = self.H_res.name()[: -len("H_res")]
        return export_parametric_residual(self.weights, prefix).bind(self.weights)


@dataclass(frozen=True, eq=False)
class ParametricResidualCasadi:
    """The residual's functions with the weights as their last input ``theta``:

    * ``H_res(q, z, theta) -> H``, ``c_res(q, qd, z, theta) -> c``,
      ``g_res(q, z, theta) -> g``, ``tau_res(q, qd, qdd, z, theta) -> tau``

    The functions depend on :attr:`architecture` only (cached per architecture, shared by
    every model of it); :attr:`theta` is the bound model's weights (``None``: unbound).
    """

    H_res: ca.Function
    c_res: ca.Function
    g_res: ca.Function
    tau_res: ca.Function
    architecture: DeLaNArchitecture
    theta: np.ndarray | None = None

    @property
    def nq(self) -> int:
        return self.architecture.nq

    @property
    def nz(self) -> int:
        return self.architecture.nz

    @property
    def n_theta(self) -> int:
        return self.architecture.n_theta

    def functions(self) -> tuple[ca.Function, ...]:
        return (self.H_res, self.c_res, self.g_res, self.tau_res)

    def bind(self, weights: DeLaNWeights | np.ndarray) -> ParametricResidualCasadi:
        """The same functions with the weights of another model (no rebuild).

        Raises:
            ConfigError: when the weights are of another architecture or not finite.
        """
        if isinstance(weights, DeLaNWeights):
            if weights.architecture != self.architecture:
                raise ConfigError(
                    f"weights of architecture {weights.architecture.key()} do not fit "
                    f"{self.architecture.key()}"
                )
            theta = weights.flat()
        else:
            theta = DeLaNWeights.from_flat(self.architecture, weights).flat()
        theta.setflags(write=False)
        return dataclasses.replace(self, theta=theta)


@functools.lru_cache(maxsize=8)
def _parametric_functions(arch: DeLaNArchitecture, prefix: str) -> tuple[ca.Function, ...]:
    q, qd, qdd = (ca.SX.sym(n, arch.nq) for n in ("q", "qd", "qdd"))
    z = ca.SX.sym("z", arch.nz)
    theta = ca.SX.sym("theta", arch.n_theta)
    H, c, g = residual_terms_parametric_sx(arch, theta, q, qd, z)
    tau = ca.mtimes(H, qdd) + c + g
    return (
        ca.Function(prefix + "H_res", [q, z, theta], [H], ["q", "z", "theta"], ["H"]),
        ca.Function(prefix + "c_res", [q, qd, z, theta], [c], ["q", "qd", "z", "theta"], ["c"]),
        ca.Function(prefix + "g_res", [q, z, theta], [g], ["q", "z", "theta"], ["g"]),
        ca.Function(
            prefix + "tau_res",
            [q, qd, qdd, z, theta],
            [tau],
            ["q", "qd", "qdd", "z", "theta"],
            ["tau"],
        ),
    )


def export_parametric_residual(
    model: ContextualDeLaN | ResidualDeLaN | DeLaNWeights | DeLaNArchitecture, prefix: str = ""
) -> ParametricResidualCasadi:
    """The residual DeLaN's functions with the weights as a runtime input ``theta``.

    Args:
        model: a (trained) model or its weights (the result is bound to them), or just an
            architecture (unbound: ``theta`` is None; see :meth:`ParametricResidualCasadi.bind`).
        prefix: prepended to the function names.
    """
    if isinstance(model, DeLaNArchitecture):
        arch, weights = model, None
    else:
        weights = model if isinstance(model, DeLaNWeights) else DeLaNWeights.from_model(model)
        arch = weights.architecture
    H, c, g, tau = _parametric_functions(arch, prefix)
    out = ParametricResidualCasadi(H, c, g, tau, arch)
    return out if weights is None else out.bind(weights)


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
