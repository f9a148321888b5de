"""The acceleration-noise correction of the fit: what it subtracts, and that it unbiases the
learned inertia where plain least squares shrinks it (errors in variables).

Linear worlds with known matrices, so that the expectations are exact and the draws many.
"""

from __future__ import annotations

import torch

from cadelac.training.objective import accel_noise_correction


def _spd(n: int, g: torch.Generator, floor: float) -> torch.Tensor:
    a = torch.randn(n, n, generator=g, dtype=torch.float64)
    return a @ a.T / n + floor * torch.eye(n, dtype=torch.float64)


def test_the_correction_is_the_expected_share_the_noise_adds() -> None:
    """``E mean_j (((H~ + H_nom) n + H~ m)_j / s_j)²`` over the noise, by Monte Carlo."""
    g = torch.Generator().manual_seed(0)
    nq, B, draws = 4, 3, 400_000
    H = torch.randn(B, nq, nq, generator=g, dtype=torch.float64) * 0.3
    h_nom = torch.stack([_spd(nq, g, 0.5) for _ in range(B)])
    v = torch.tensor([0.1, 0.2, 0.05, 0.3], dtype=torch.float64)
    a = torch.tensor([0.02, 0.0, 0.1, 0.05], dtype=torch.float64)
    s = torch.tensor([1.0, 0.5, 2.0, 0.8], dtype=torch.float64)
    n = torch.randn(draws, B, nq, generator=g, dtype=torch.float64) * v.sqrt()
    m = torch.randn(draws, B, nq, generator=g, dtype=torch.float64) * a.sqrt()
    r = torch.einsum("bjk,dbk->dbj", H + h_nom, n) + torch.einsum("bjk,dbk->dbj", H, m)
    monte_carlo = (r / s).square().mean()
    want = accel_noise_correction(H, h_nom, v, a, s)
    torch.testing.assert_close(monte_carlo, want, rtol=1e-2, atol=0.0)
    # without the augmentation's share, only the data's noise (in input and target)
    r_data = torch.einsum("bjk,dbk->dbj", H + h_nom, n)
    torch.testing.assert_close(
        (r_data / s).square().mean(),
        accel_noise_correction(H, h_nom, v, None, s),
        rtol=1e-2,
        atol=0.0,
    )


def _fit_inertia(
    x: torch.Tensor,
    y: torch.Tensor,
    h_nom: torch.Tensor,
    v: torch.Tensor,
    s: torch.Tensor,
    corrected: bool,
) -> torch.Tensor:
    """The constant symmetric ``H~`` that minimises the (corrected) normalised fit of
    ``y ≈ H~ x``: the loss is quadratic, so LBFGS lands on its minimum."""
    nq = x.shape[1]
    rows, cols = torch.triu_indices(nq, nq)
    theta = torch.zeros(rows.numel(), dtype=x.dtype, requires_grad=True)
    opt = torch.optim.LBFGS(
        [theta], max_iter=200, tolerance_grad=1e-12, line_search_fn="strong_wolfe"
    )

    def matrix() -> torch.Tensor:
        upper = torch.zeros(nq, nq, dtype=x.dtype).index_put((rows, cols), theta)
        return upper + upper.triu(1).T

    def closure() -> torch.Tensor:
        opt.zero_grad()
        H = matrix()
        loss = ((x @ H.T - y) / s).square().mean()
        if corrected:
            loss = loss - accel_noise_correction(H[None], h_nom[None], v, None, s)
        loss.backward()
        return loss

    opt.step(closure)
    return matrix().detach()


def test_the_corrected_fit_keeps_the_inertia_that_plain_least_squares_shrinks() -> None:
    """``y = ΔH qdd - H_nom n`` against ``x = qdd + n``: the residual of an inverse-dynamics
    target whose nominal part was evaluated at the noisy acceleration. Plain least squares
    lands near ``(ΔH var(qdd) - H_nom v) / (var(qdd) + v)``; the corrected fit on ``ΔH``."""
    g = torch.Generator().manual_seed(1)
    N = 400_000
    dH = torch.tensor([[0.30, 0.05], [0.05, 0.20]], dtype=torch.float64)
    h_nom = torch.tensor([[1.0, 0.1], [0.1, 0.8]], dtype=torch.float64)
    v = torch.tensor([0.125, 0.125], dtype=torch.float64)
    s = torch.tensor([0.6, 0.4], dtype=torch.float64)
    qdd = torch.randn(N, 2, generator=g, dtype=torch.float64)
    n = torch.randn(N, 2, generator=g, dtype=torch.float64) * v.sqrt()
    x, y = qdd + n, qdd @ dH.T - n @ h_nom.T
    plain = _fit_inertia(x, y, h_nom, v, s, corrected=False)
    fixed = _fit_inertia(x, y, h_nom, v, s, corrected=True)
    torch.testing.assert_close(fixed, dH, rtol=0.0, atol=0.01)
    shrunk = (dH - h_nom * 0.125) / 1.125
    torch.testing.assert_close(plain, shrunk, rtol=0.0, atol=0.01)
    assert float(plain[0, 0]) < 0.6 * float(dH[0, 0])  # the pull the correction removes
