"""Exact q-derivatives of the DeLaN networks, in float64, against autograd and finite
differences."""

from __future__ import annotations

import pytest
import torch

from cadelac.dynamics.delan import ResidualDeLaN
from cadelac.dynamics.mlp import JacobianMLP

NQ, NZ = 7, 10


def _perturb(module: torch.nn.Module, seed: int, scale: float = 0.5) -> None:
    # Default inits give near-linear networks; larger weights exercise the nonlinearity.
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))


def _inputs(B: int, seed: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(B, n, generator=g, dtype=torch.float64) for n in (NQ, NQ, NQ, NZ))


@pytest.mark.parametrize("activation", ["tanh", "softplus"])
def test_mlp_jacobian_matches_autograd_and_finite_differences(activation: str) -> None:
    torch.manual_seed(0)
    net = JacobianMLP(NQ, NZ, (30, 20), 5, activation).double()
    _perturb(net, 1)
    q, _, _, z = _inputs(4, 2)
    y, J = net(q, z)
    assert J.shape == (4, NQ, 5)
    torch.testing.assert_close(y, net.value(q, z), rtol=0, atol=1e-13)
    for b in range(4):
        J_ad = torch.autograd.functional.jacobian(
            lambda qq, b=b: net.value(qq[None], z[b : b + 1])[0], q[b]
        )
        torch.testing.assert_close(J[b], J_ad.T, rtol=0, atol=1e-12)
        h = 1e-6
        for k in range(NQ):
            e = torch.zeros(NQ, dtype=torch.float64)
            e[k] = h
            fd = net.value((q[b] + e)[None], z[b : b + 1]) - net.value(
                (q[b] - e)[None], z[b : b + 1]
            )
            torch.testing.assert_close(J[b, k], fd[0] / (2 * h), rtol=0, atol=1e-8)


def _naive_tau(delan: ResidualDeLaN, q, qd, qdd, z) -> torch.Tensor:
    """tau_res by nested autograd: the DeLaN equation taken literally."""
    out = []
    for b in range(q.shape[0]):
        zb = z[b : b + 1]

        def H_of(qq: torch.Tensor, zb: torch.Tensor = zb) -> torch.Tensor:
            return delan.mass_matrix(qq[None], zb)[0]

        dH = torch.autograd.functional.jacobian(H_of, q[b])  # [i, j, k] = dH_ij / dq_k
        Hdot = dH @ qd[b]
        quad = torch.einsum("i,ijk,j->k", qd[b], dH, qd[b])
        gV = torch.autograd.functional.jacobian(
            lambda qq, zb=zb: delan.potential(qq[None], zb)[0], q[b]
        )
        out.append(H_of(q[b]) @ qdd[b] + Hdot @ qd[b] - 0.5 * quad + gV)
    return torch.stack(out)


def test_delan_terms_match_nested_autograd() -> None:
    torch.manual_seed(0)
    delan = ResidualDeLaN(NQ, NZ).double()
    _perturb(delan, 3)
    delan.potential_scale.fill_(4.0)
    q, qd, qdd, z = _inputs(6, 4)
    tau = delan(q, qd, qdd, z)
    torch.testing.assert_close(tau, _naive_tau(delan, q, qd, qdd, z), rtol=0, atol=1e-11)
    H, c, g = delan.terms(q, qd, z)
    torch.testing.assert_close(tau, (H @ qdd.unsqueeze(-1)).squeeze(-1) + c + g, rtol=0, atol=1e-12)


def test_delan_parameter_gradients_match_nested_autograd() -> None:
    # The training loss back-propagates through the forward-mode Jacobians: check it too.
    torch.manual_seed(0)
    delan = ResidualDeLaN(NQ, NZ).double()
    _perturb(delan, 5)
    q, qd, qdd, z = _inputs(3, 6)
    params = list(delan.parameters())
    g_fast = torch.autograd.grad(
        delan(q, qd, qdd, z).square().sum(), params, materialize_grads=True
    )
    with torch.enable_grad():
        loss = _naive_tau_graph(delan, q, qd, qdd, z).square().sum()
        g_ref = torch.autograd.grad(loss, params, materialize_grads=True)
    for a, b in zip(g_fast, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10)


def _naive_tau_graph(delan: ResidualDeLaN, q, qd, qdd, z) -> torch.Tensor:
    """Like ``_naive_tau`` but differentiable in the parameters (create_graph)."""
    q = q.clone().requires_grad_(True)
    H = delan.mass_matrix(q, z)
    quad = torch.einsum("bi,bij,bj->b", qd, H, qd)
    dquad = torch.autograd.grad(quad.sum(), q, create_graph=True)[0]
    Hqd = (H @ qd.unsqueeze(-1)).squeeze(-1)
    Hdot_qd = torch.stack(
        [
            torch.autograd.grad(Hqd[:, i].sum(), q, create_graph=True)[0].mul(qd).sum(-1)
            for i in range(NQ)
        ],
        dim=-1,
    )
    gV = torch.autograd.grad(delan.potential(q, z).sum(), q, create_graph=True)[0]
    return (H @ qdd.unsqueeze(-1)).squeeze(-1) + Hdot_qd - 0.5 * dquad + gV
