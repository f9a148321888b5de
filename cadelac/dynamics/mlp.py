"""An MLP on ``[cos q, sin q, z]`` that returns its output *and* its exact Jacobian in q.

DeLaN needs ``d f / d q`` of its networks inside the loss (the Coriolis and gravity terms).
Nesting reverse-mode autograd (``create_graph=True``) for that costs a second backward graph
per sample; instead the Jacobian is pushed forward layer by layer (forward-mode AD written
out by hand), which is exact and costs a few batched matmuls:

    x = [cos q, sin q, z]                       dx/dq_k = [-sin q_k e_k, cos q_k e_k, 0]
    a_1 = W_1 x + b_1,  h_1 = σ(a_1)            J_1 = diag(σ'(a_1)) W_1 dx/dq
    a_l = W_l h_{l-1} + b_l,  h_l = σ(a_l)      J_l = diag(σ'(a_l)) W_l J_{l-1}
    y = W_o h_L + b_o                           dy/dq = W_o J_L

Jacobians are stored "derivative index first", ``J[b, k, :] = d(·)/d q_k``, shape
(B, nq, width), so every layer is one ``(B·nq, width) @ (width, width')`` product.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor, nn

from cadelac.delan.architecture import ACTIVATIONS
from cadelac.errors import ConfigError


def activation_and_slope(a: Tensor, name: str) -> tuple[Tensor, Tensor]:
    """``σ(a)`` and ``σ'(a)`` for the supported activations."""
    if name == "tanh":
        h = torch.tanh(a)
        return h, 1.0 - h * h
    if name == "softplus":
        return nn.functional.softplus(a), torch.sigmoid(a)
    raise ConfigError(f"unknown activation {name!r}; choose one of {ACTIVATIONS}")


class JacobianMLP(nn.Module):
    """``y = f([cos q, sin q, z])`` with ``dy/dq`` by forward-mode propagation.

    Args:
        nq: number of joints (the angle inputs).
        nz: size of the context input z (may be 0).
        hidden: hidden layer widths, e.g. ``(30, 20)``.
        n_out: output width.
        activation: ``"tanh"`` (paper) or ``"softplus"``.
    """

    def __init__(
        self, nq: int, nz: int, hidden: Sequence[int], n_out: int, activation: str = "tanh"
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ConfigError(f"unknown activation {activation!r}; choose one of {ACTIVATIONS}")
        if nq < 1 or nz < 0 or n_out < 1 or any(w < 1 for w in hidden):
            raise ConfigError(f"invalid MLP sizes nq={nq}, nz={nz}, hidden={hidden}, out={n_out}")
        self.nq, self.nz, self.activation = nq, nz, activation
        widths = [2 * nq + nz, *hidden, n_out]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(widths))

    @property
    def linears(self) -> list[nn.Linear]:
        """The dense layers, input first."""
        return cast(list[nn.Linear], list(self.layers))

    def forward(self, q: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """Output (B, n_out) and Jacobian ``J[b, k, j] = d y_j / d q_k``, shape (B, nq, n_out).

        Args:
            q: joint positions (B, nq) [rad].
            z: context (B, nz).
        """
        nq = self.nq
        cos, sin = torch.cos(q), torch.sin(q)
        layers = self.linears
        first = layers[0]
        W = first.weight
        a = torch.addmm(first.bias, torch.cat((cos, sin, z), dim=-1), W.t())
        # d a / d q_k = -sin q_k W[:, k] + cos q_k W[:, nq + k]: a broadcast, no matmul needed.
        J = cos.unsqueeze(-1) * W[:, nq : 2 * nq].t() - sin.unsqueeze(-1) * W[:, :nq].t()
        h, slope = activation_and_slope(a, self.activation)
        J = J * slope.unsqueeze(1)
        for layer in layers[1:-1]:
            a = torch.addmm(layer.bias, h, layer.weight.t())
            J = J @ layer.weight.t()
            h, slope = activation_and_slope(a, self.activation)
            J = J * slope.unsqueeze(1)
        last = layers[-1]
        y = torch.addmm(last.bias, h, last.weight.t())
        return y, J @ last.weight.t()

    def value(self, q: Tensor, z: Tensor) -> Tensor:
        """Output only (B, n_out): the plain network, for reference and autograd checks."""
        h = torch.cat((torch.cos(q), torch.sin(q), z), dim=-1)
        layers = self.linears
        for layer in layers[:-1]:
            h, _ = activation_and_slope(layer(h), self.activation)
        out: Tensor = layers[-1](h)
        return out
