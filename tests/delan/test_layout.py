"""The one layout of L's entries is the order trained checkpoints were written in."""

from __future__ import annotations

import numpy as np
import torch

from cadelac.delan import n_tril, tril_layout
from cadelac.dynamics import ResidualDeLaN


def test_diagonal_first_then_the_strict_lower_triangle_in_torch_order() -> None:
    for n in (1, 2, 7):
        rows, cols = tril_layout(n)
        lower_r, lower_c = torch.tril_indices(n, n, -1)
        assert rows.tolist() == [*range(n), *lower_r.tolist()]
        assert cols.tolist() == [*range(n), *lower_c.tolist()]
        assert rows.shape == (n_tril(n),) and bool(np.all(cols <= rows))


def test_the_torch_model_assembles_L_by_it() -> None:
    delan = ResidualDeLaN(3, 1, hidden=(4,))
    entries = torch.arange(1.0, n_tril(3) + 1).unsqueeze(0)
    L = delan._assemble(entries)[0]
    rows, cols = tril_layout(3)
    for k, (i, j) in enumerate(zip(rows, cols, strict=True)):
        assert L[i, j] == k + 1
    assert torch.count_nonzero(L) == n_tril(3)
