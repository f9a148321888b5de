"""What a residual DeLaN is, independent of its weights: sizes, activations and eps.

Generated code whose weights are an input (the parametric CasADi functions, the C kernel)
depends on this and nothing else, so one compiled library serves every trained model of an
architecture; :meth:`DeLaNArchitecture.key` names it in cache keys and C symbols.
"""

from __future__ import annotations

from dataclasses import dataclass

from cadelac.delan.layout import n_tril

#: Hidden-layer activations of the DeLaN's MLPs (their last layer is linear).
ACTIVATIONS = ("tanh", "softplus")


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
    """The residual DeLaN's structure: two MLPs on ``x = [cos q, sin q, z]`` (width
    ``2 nq + nz``), the inertia one with ``nL = nq (nq + 1) / 2`` outputs (the entries of L,
    :mod:`cadelac.delan.layout`), the potential one with a single output, and the offset
    ``eps`` of L's diagonal ``softplus(·) + eps``.

    ``theta`` (size :attr:`n_theta`) is laid out as: the inertia MLP's layers, each ``W_l``
    column-major (CasADi's ``reshape`` order) followed by ``b_l``, then the potential MLP's
    layers the same way, then ``potential_scale`` (see
    :meth:`cadelac.delan.weights.DeLaNWeights.flat`).
    """

    nq: int
    nz: int
    eps: float
    inertia: MLPArchitecture
    potential: MLPArchitecture

    @property
    def n_in(self) -> int:
        """Width of the networks' input ``[cos q, sin q, z]``."""
        return 2 * self.nq + self.nz

    @property
    def n_tril(self) -> int:
        """Outputs of the inertia MLP (entries of L)."""
        return n_tril(self.nq)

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
