"""Physical consistency of the learned residual: SPD inertia, passivity (skew symmetry),
energy balance along a trajectory, and an inverse/forward dynamics round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cadelac.dynamics.delan import ResidualDeLaN
from cadelac.robot import NominalModel

NQ, NZ = 7, 10


@pytest.fixture(scope="module")
def delan() -> ResidualDeLaN:
    torch.manual_seed(0)
    model = ResidualDeLaN(NQ, NZ).double()
    g = torch.Generator().manual_seed(11)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    model.potential_scale.fill_(5.0)
    return model


@pytest.fixture(scope="module")
def delan_friction() -> ResidualDeLaN:
    """The same with the friction term, its gains near the FR3's (0.21 N·m·s/rad, ~0.5 N·m)."""
    torch.manual_seed(0)
    model = ResidualDeLaN(NQ, NZ, friction="viscous_coulomb").double()
    g = torch.Generator().manual_seed(11)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g, dtype=p.dtype))
        assert model.friction_viscous_raw is not None and model.friction_coulomb_raw is not None
        model.friction_viscous_raw.fill_(-1.45)  # softplus: 0.21
        model.friction_coulomb_raw.copy_(torch.linspace(-1.0, 0.5, NQ, dtype=torch.float64))
    model.potential_scale.fill_(5.0)
    return model


def _batch(B: int, seed: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    q = 2.0 * torch.rand(B, NQ, generator=g, dtype=torch.float64) - 1.0
    return q, *(torch.randn(B, n, generator=g, dtype=torch.float64) for n in (NQ, NQ, NZ))


def test_total_inertia_is_symmetric_positive_definite(
    delan: ResidualDeLaN, panda_nominal: NominalModel
) -> None:
    q, _, _, z = _batch(64, 1)
    H_res = delan.mass_matrix(q, z)
    H_nom = torch.from_numpy(np.stack([panda_nominal.mass_matrix(qi) for qi in q.numpy()]))
    for H in (H_res, H_nom + H_res):
        torch.testing.assert_close(H, H.transpose(-1, -2), rtol=0, atol=1e-12)
        assert torch.linalg.eigvalsh(H).min() > 0.0
    # diag(L) >= eps, so det(H~) = prod(diag L)^2 >= eps^(2 nq).
    assert torch.linalg.det(H_res).min() >= 0.1 ** (2 * NQ) * (1 - 1e-9)


def test_mass_matrix_jacobian_matches_autograd(delan: ResidualDeLaN) -> None:
    q, _, _, z = _batch(2, 2)
    dH = delan.mass_matrix_jacobian(q, z)
    for b in range(2):
        ref = torch.autograd.functional.jacobian(
            lambda qq, b=b: delan.mass_matrix(qq[None], z[b : b + 1])[0], q[b]
        )
        torch.testing.assert_close(dH[b], ref.permute(2, 0, 1), rtol=0, atol=1e-12)


def test_coriolis_matrix_is_consistent_and_passive(delan: ResidualDeLaN) -> None:
    q, qd, _, z = _batch(16, 3)
    C = delan.coriolis_matrix(q, qd, z)
    _, c, _ = delan.terms(q, qd, z)
    torch.testing.assert_close((C @ qd.unsqueeze(-1)).squeeze(-1), c, rtol=0, atol=1e-12)
    Hdot = torch.einsum("bkij,bk->bij", delan.mass_matrix_jacobian(q, z), qd)
    N = Hdot - 2.0 * C
    torch.testing.assert_close(N, -N.transpose(-1, -2), rtol=0, atol=1e-12)
    # Skew symmetry means the Coriolis term does no work: qd^T (Hdot/2 - C) qd = 0.
    assert N.abs().max() > 1e-3  # and is not trivially zero


@pytest.mark.parametrize("with_friction", [False, True])
def test_energy_balance_along_a_trajectory(
    delan: ResidualDeLaN, delan_friction: ResidualDeLaN, with_friction: bool
) -> None:
    """qd^T tau_res = d/dt (T~ + V~) + qd^T d~ with qd^T d~ >= 0: the Euler-Lagrange part
    conserves energy, the friction term only ever dissipates it."""
    delan = delan_friction if with_friction else delan
    g = torch.Generator().manual_seed(4)
    a, w, phi = (torch.rand(NQ, generator=g, dtype=torch.float64) for _ in range(3))
    q0 = torch.randn(NQ, generator=g, dtype=torch.float64)
    z = torch.randn(1, NZ, generator=g, dtype=torch.float64).expand(41, NZ)
    omega = 1.0 + 2.0 * w

    def state(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        arg = omega * t[:, None] + phi
        return q0 + a * torch.sin(arg), a * omega * torch.cos(arg), -a * omega**2 * torch.sin(arg)

    def energy(t: torch.Tensor) -> torch.Tensor:
        q, qd, _ = state(t)
        return delan.kinetic_energy(q, qd, z) + delan.potential(q, z)

    t = torch.linspace(0.0, 2.0 * math.pi, 41, dtype=torch.float64)
    q, qd, qdd = state(t)
    power = (qd * delan(q, qd, qdd, z)).sum(-1)
    h = 1e-5
    dE_dt = (energy(t + h) - energy(t - h)) / (2 * h)
    d = delan.dissipation(qd)
    assert (d is None) != with_friction
    dissipated = torch.zeros_like(power) if d is None else (qd * d).sum(-1)
    torch.testing.assert_close(power - dissipated, dE_dt, rtol=1e-6, atol=1e-6)
    if with_friction:
        assert (qd * d).min() >= 0.0 and dissipated.min() > 0.1  # per joint, and in total
    assert power.abs().max() > 1.0  # a non-trivial exchange of energy was checked


@pytest.mark.parametrize("with_friction", [False, True])
def test_inverse_then_forward_dynamics_round_trip(
    delan: ResidualDeLaN,
    delan_friction: ResidualDeLaN,
    panda_nominal: NominalModel,
    with_friction: bool,
) -> None:
    delan = delan_friction if with_friction else delan
    q, qd, qdd, z = _batch(8, 5)
    qn, qdn, qddn = (x.numpy() for x in (q, qd, qdd))
    tau_nom = torch.from_numpy(panda_nominal.rnea_batch(qn, qdn, qddn))
    tau = tau_nom + delan(q, qd, qdd, z)
    H_nom = torch.from_numpy(np.stack([panda_nominal.mass_matrix(x) for x in qn]))
    bias = torch.from_numpy(
        np.stack([panda_nominal.nonlinear_effects(x, v) for x, v in zip(qn, qdn, strict=True)])
    )
    qdd_back = delan.forward_dynamics(q, qd, tau, z, H_nom, bias)
    torch.testing.assert_close(qdd_back, qdd, rtol=0, atol=1e-9)
