"""Residual, context-conditioned Deep Lagrangian Network (the paper's Sec. III-B/C).

The residual between the real arm and its nominal model has the Euler-Lagrange form

    tau_res = H~(q, z) qdd + c~(q, qd, z) + g~(q, z)                                  [N·m]
    H~ = L L^T,  L lower triangular, diag(L) = softplus(l_d) + eps                      [kg·m²]
    c~ = dH~/dt qd - 1/2 d/dq (qd^T H~ qd)                                             [N·m]
    g~ = d V~ / dq,  V~ = s_V · v(q, z)                                                [N·m]
    d~ = b ⊙ qd + f ⊙ tanh(qd / v_s),  b, f = softplus(·)   (optional, not in the paper) [N·m]

with two MLPs on ``[cos q, sin q, z]``: one for ``(l_d, l_o)`` (diagonal and strictly lower
entries of L, placed by :func:`cadelac.delan.layout.tril_layout`) and one for the scalar
``v``; ``tau_res = H~ qdd + c~ + g~ + d~`` (``d~ = 0`` without the friction term,
:mod:`cadelac.delan.friction`). ``s_V`` is a fixed gain (a buffer set from the data's
residual-torque scale) so that a tanh network of unit-sized outputs can express gravity
residuals of tens of N·m without waiting for Adam to grow the last layer. The torch-free
description of the same network and its one CasADi expression live in :mod:`cadelac.delan`;
this module is tested against it.

Everything is computed from the factor L and its exact q-Jacobian (``JacobianMLP``), never
by nested autograd and never by forming dH/dq in the loss:

    u = L^T qd,  L' = sum_k dL/dq_k qd_k,  w = L'^T qd
    dH~/dt qd = L' u + L w,     1/2 d/dq_k (qd^T H~ qd) = qd^T (dL/dq_k) u
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from cadelac.delan.architecture import DeLaNArchitecture, MLPArchitecture, check_friction
from cadelac.delan.layout import n_tril, tril_layout
from cadelac.dynamics.mlp import JacobianMLP
from cadelac.errors import ConfigError

#: Initial viscous [N·m·s/rad] and Coulomb [N·m] gains of the friction term: small against
#: the FR3's 0.21 and 0.25–1.14 (:mod:`cadelac.robot.joints`), so it starts near the paper's
#: model and the fit grows it.
FRICTION_INIT = 0.1


class DeLaNTerms(NamedTuple):
    """The residual's equation-of-motion terms at a batch of states."""

    H: Tensor  # (B, nq, nq) [kg·m²], symmetric positive definite
    c: Tensor  # (B, nq) [N·m], Coriolis and centrifugal torque c~ = C~ qd
    g: Tensor  # (B, nq) [N·m], gravity-like torque dV~/dq


def gram(L: Tensor) -> Tensor:
    """``L L^T`` for a batch of factors (B, n, n).

    Inside ``torch.compile`` this is written as a broadcast product and a sum, which inductor
    fuses with its neighbours into one loop, where an extern ``bmm`` of many 7×7 matrices
    would be a separate call, forward and twice in backward. Eagerly, ``bmm`` is the faster
    form.
    """
    if torch.compiler.is_compiling():
        return (L.unsqueeze(-2) * L.unsqueeze(-3)).sum(-1)
    return L @ L.transpose(-1, -2)


class ResidualDeLaN(nn.Module):
    """``tau_res = f~^-1(q, qd, qdd; z)`` with the DeLaN structure.

    Args:
        nq: number of joints.
        nz: size of the context vector z.
        hidden: hidden widths of both MLPs (paper: ``(30, 20)``).
        activation: ``"tanh"`` (paper) or ``"softplus"``.
        eps: offset of the Cholesky diagonal (paper: 0.1); ``det L >= eps^nq`` keeps H~
            positive definite.
        potential_scale: gain ``s_V`` on the potential network's output [J].
        friction: ``"none"`` (the paper) or ``"viscous_coulomb"``: the per-joint term
            ``d~`` with learned ``b = softplus(beta)``, ``f = softplus(phi)``, both starting
            at :data:`FRICTION_INIT`.
        friction_velocity: ``v_s`` of ``tanh(qd / v_s)`` [rad/s].
    """

    tril_scatter: Tensor
    potential_scale: Tensor

    def __init__(
        self,
        nq: int,
        nz: int,
        hidden: Sequence[int] = (30, 20),
        activation: str = "tanh",
        eps: float = 0.1,
        potential_scale: float = 1.0,
        friction: str = "none",
        friction_velocity: float = 0.1,
    ) -> None:
        super().__init__()
        if not eps > 0.0:
            raise ConfigError(f"Cholesky diagonal offset eps must be > 0, got {eps}")
        if not potential_scale > 0.0:
            raise ConfigError(f"potential_scale must be > 0, got {potential_scale}")
        check_friction(friction, friction_velocity)
        self.nq, self.nz, self.eps = nq, nz, float(eps)
        self.friction, self.friction_velocity = friction, float(friction_velocity)
        self.friction_viscous_raw: nn.Parameter | None = None
        self.friction_coulomb_raw: nn.Parameter | None = None
        if friction != "none":
            # softplus^-1 of the initial gain; Adam moves the raw values by ~lr a step.
            raw = math.log(math.expm1(FRICTION_INIT))
            self.friction_viscous_raw = nn.Parameter(torch.full((nq,), raw))
            self.friction_coulomb_raw = nn.Parameter(torch.full((nq,), raw))
        self.n_tril = n_tril(nq)
        self.inertia_net = JacobianMLP(nq, nz, hidden, self.n_tril, activation)
        self.potential_net = JacobianMLP(nq, nz, hidden, 1, activation)
        rows, cols = (torch.from_numpy(t) for t in tril_layout(nq))
        # L_flat = entries @ S: one small matmul assembles every L of the batch.
        S = torch.zeros(self.n_tril, nq * nq)
        S[torch.arange(self.n_tril), rows * nq + cols] = 1.0
        self.register_buffer("tril_scatter", S, persistent=False)
        self.register_buffer("potential_scale", torch.tensor(float(potential_scale)))

    @property
    def architecture(self) -> DeLaNArchitecture:
        """The torch-free description of this network (sizes, activations, eps)."""

        def arch(net: JacobianMLP) -> MLPArchitecture:
            layers = net.linears
            widths = (layers[0].in_features, *(layer.out_features for layer in layers))
            return MLPArchitecture(widths, net.activation)

        return DeLaNArchitecture(
            self.nq,
            self.nz,
            self.eps,
            arch(self.inertia_net),
            arch(self.potential_net),
            friction=self.friction,
            friction_velocity=self.friction_velocity,
        )

    # --- the Cholesky factor ----------------------------------------------------------------
    def _factor(self, q: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """``L`` (B, nq, nq) and ``dL/dq`` as entries, shape (B, nq, nL) (diagonal first)."""
        raw, draw = self.inertia_net(q, z)
        nq = self.nq
        d_raw = raw[:, :nq]
        entries = torch.cat((nn.functional.softplus(d_raw) + self.eps, raw[:, nq:]), dim=-1)
        # softplus' = sigmoid, applied to the diagonal columns of the Jacobian only.
        dentries = torch.cat(
            (draw[..., :nq] * torch.sigmoid(d_raw).unsqueeze(1), draw[..., nq:]), -1
        )
        L = (entries @ self.tril_scatter).view(-1, nq, nq)
        return L, dentries

    def _assemble(self, entries: Tensor) -> Tensor:
        return (entries @ self.tril_scatter).view(-1, self.nq, self.nq)

    def _flatten_tril(self, M: Tensor) -> Tensor:
        """Entries of ``M`` (B, nq, nq) at L's positions, (B, nL)."""
        return M.reshape(M.shape[0], -1) @ self.tril_scatter.t()

    # --- energies and terms -----------------------------------------------------------------
    def mass_matrix(self, q: Tensor, z: Tensor) -> Tensor:
        """``H~(q, z) = L L^T`` (B, nq, nq) [kg·m²]."""
        L, _ = self._factor(q, z)
        return gram(L)

    def potential(self, q: Tensor, z: Tensor) -> Tensor:
        """``V~(q, z)`` (B,) [J]."""
        v, _ = self.potential_net(q, z)
        return self.potential_scale * v[:, 0]

    def gravity(self, q: Tensor, z: Tensor) -> Tensor:
        """``g~ = dV~/dq`` (B, nq) [N·m]."""
        _, dv = self.potential_net(q, z)
        return self.potential_scale * dv[..., 0]

    def friction_gains(self) -> tuple[Tensor, Tensor] | None:
        """``(b, f)`` (nq,) each, [N·m·s/rad] and [N·m], or None without the friction term."""
        if self.friction_viscous_raw is None or self.friction_coulomb_raw is None:
            return None
        softplus = nn.functional.softplus
        return softplus(self.friction_viscous_raw), softplus(self.friction_coulomb_raw)

    def dissipation(self, qd: Tensor) -> Tensor | None:
        """``d~ = b ⊙ qd + f ⊙ tanh(qd / v_s)`` (B, nq) [N·m], or None without the term."""
        gains = self.friction_gains()
        if gains is None:
            return None
        b, f = gains
        return b * qd + f * torch.tanh(qd / self.friction_velocity)

    def kinetic_energy(self, q: Tensor, qd: Tensor, z: Tensor) -> Tensor:
        """``T~ = 1/2 qd^T H~ qd`` (B,) [J]."""
        L, _ = self._factor(q, z)
        u = (L.transpose(-1, -2) @ qd.unsqueeze(-1)).squeeze(-1)
        return 0.5 * (u * u).sum(-1)

    def _coriolis(self, L: Tensor, dentries: Tensor, qd: Tensor) -> Tensor:
        """``c~ = dH~/dt qd - 1/2 d/dq (qd^T H~ qd)`` (B, nq) from L and its Jacobian."""
        qd_col = qd.unsqueeze(-1)
        u = L.transpose(-1, -2) @ qd_col  # (B, nq, 1)
        Ldot = self._assemble((qd.unsqueeze(1) @ dentries).squeeze(1))  # sum_k dL/dq_k qd_k
        w = Ldot.transpose(-1, -2) @ qd_col
        # 1/2 d/dq_k (qd^T L L^T qd) = sum_(i,j) dL_ij/dq_k qd_i u_j over L's entries.
        outer = self._flatten_tril(qd_col @ u.transpose(-1, -2))  # (B, nL)
        half_grad = (dentries @ outer.unsqueeze(-1)).squeeze(-1)
        return (Ldot @ u + L @ w).squeeze(-1) - half_grad

    def terms(self, q: Tensor, qd: Tensor, z: Tensor) -> DeLaNTerms:
        """``H~`` (B, nq, nq), ``c~`` (B, nq) and ``g~`` (B, nq) at (q [rad], qd [rad/s], z)."""
        L, dentries = self._factor(q, z)
        return DeLaNTerms(gram(L), self._coriolis(L, dentries, qd), self.gravity(q, z))

    def forward(self, q: Tensor, qd: Tensor, qdd: Tensor, z: Tensor) -> Tensor:
        """Residual inverse dynamics ``tau_res = H~ qdd + c~ + g~ + d~`` (B, nq) [N·m].

        Args:
            q, qd, qdd: (B, nq) [rad], [rad/s], [rad/s²].
            z: context (B, nz).
        """
        return self.inverse_dynamics_and_inertia(q, qd, qdd, z)[0]

    def inverse_dynamics_and_inertia(
        self, q: Tensor, qd: Tensor, qdd: Tensor, z: Tensor
    ) -> tuple[Tensor, Tensor]:
        """``tau_res`` (B, nq) [N·m] and ``H~`` (B, nq, nq) [kg·m²] from one evaluation of the
        inertia network (what the training loss and its inertia priors need)."""
        L, dentries = self._factor(q, z)
        H = gram(L)
        tau = (H @ qdd.unsqueeze(-1)).squeeze(-1)
        tau = tau + self._coriolis(L, dentries, qd) + self.gravity(q, z)
        d = self.dissipation(qd)
        return (tau if d is None else tau + d), H

    # --- analysis helpers (tests, diagnostics; not used in training) -------------------------
    def mass_matrix_jacobian(self, q: Tensor, z: Tensor) -> Tensor:
        """``dH~/dq_k`` (B, nq_k, nq, nq) = dL_k L^T + L dL_k^T."""
        L, dentries = self._factor(q, z)
        B, nq = q.shape
        dL = (dentries.reshape(B * nq, -1) @ self.tril_scatter).view(B, nq, nq, nq)
        LdLt = dL @ L.transpose(-1, -2).unsqueeze(1)
        return LdLt + LdLt.transpose(-1, -2)

    def coriolis_matrix(self, q: Tensor, qd: Tensor, z: Tensor) -> Tensor:
        """Christoffel-form ``C~`` (B, nq, nq) [N·m·s] with ``C~ qd = c~`` and
        ``dH~/dt - 2 C~`` skew-symmetric:
        ``C_ij = 1/2 sum_k (dH_ij/dq_k + dH_ik/dq_j - dH_jk/dq_i) qd_k``.
        """
        dH = self.mass_matrix_jacobian(q, z)  # [b, k, i, j] = dH_ij/dq_k
        t1 = torch.einsum("bkij,bk->bij", dH, qd)
        t2 = torch.einsum("bjik,bk->bij", dH, qd)
        t3 = torch.einsum("bijk,bk->bij", dH, qd)
        return 0.5 * (t1 + t2 - t3)

    def forward_dynamics(
        self, q: Tensor, qd: Tensor, tau: Tensor, z: Tensor, H_nom: Tensor, bias_nom: Tensor
    ) -> Tensor:
        """Joint accelerations (B, nq) [rad/s²] of nominal + residual model:
        ``(H + H~) qdd = tau - (C qd + g) - c~ - g~ - d~``, solved by Cholesky (never
        inverted).

        Args:
            tau: applied joint torques (B, nq) [N·m].
            H_nom: nominal mass matrix (B, nq, nq) [kg·m²].
            bias_nom: nominal ``C qd + g`` (B, nq) [N·m].
        """
        H, c, g = self.terms(q, qd, z)
        d = self.dissipation(qd)
        chol = torch.linalg.cholesky(H_nom + H)
        rhs = (tau - bias_nom - c - g - (0.0 if d is None else d)).unsqueeze(-1)
        return torch.cholesky_solve(rhs, chol).squeeze(-1)
