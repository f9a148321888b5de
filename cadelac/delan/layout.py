"""Where the inertia network's outputs go in the Cholesky factor L: the one definition.

The inertia MLP emits ``nL = nq (nq + 1) / 2`` numbers. Entry ``k`` lands at
``L[rows[k], cols[k]]`` with the diagonal first (``k < nq``: ``L_kk``, before
``softplus + eps``), then the strictly lower triangle in row-major order
(``(1, 0), (2, 0), (2, 1), (3, 0), ...``, the order of ``torch.tril_indices(nq, nq, -1)``).

Trained checkpoints depend on this order, and so do the torch model, the CasADi expression
and the C kernel: all three take it from here.
"""

from __future__ import annotations

import numpy as np


def n_tril(nq: int) -> int:
    """Entries of an (nq, nq) lower-triangular matrix, ``nq (nq + 1) / 2``."""
    return nq * (nq + 1) // 2


def tril_layout(nq: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices (int64, shapes (nL,)) of L's entries in network-output order:
    the diagonal, then the strictly lower triangle row-major."""
    lower = [(i, j) for i in range(nq) for j in range(i)]
    rows = np.array([*range(nq), *(i for i, _ in lower)], dtype=np.int64)
    cols = np.array([*range(nq), *(j for _, j in lower)], dtype=np.int64)
    return rows, cols
