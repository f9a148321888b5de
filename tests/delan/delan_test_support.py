"""Random residual-DeLaN weights of a small architecture, as numpy (no torch)."""

from __future__ import annotations

import itertools

import numpy as np

from cadelac.delan import DeLaNWeights, MLPWeights


def _mlp(rng: np.random.Generator, widths: list[int], act: str) -> MLPWeights:
    Ws = tuple(rng.normal(size=(b, a)) for a, b in itertools.pairwise(widths))
    return MLPWeights(Ws, tuple(rng.normal(size=W.shape[0]) for W in Ws), act)


def weights(seed: int = 0, act: str = "tanh", nq: int = 3, nz: int = 2) -> DeLaNWeights:
    rng = np.random.default_rng(seed)
    n_in = 2 * nq + nz
    return DeLaNWeights(
        nq,
        nz,
        0.1,
        2.5,
        _mlp(rng, [n_in, 5, 4, nq * (nq + 1) // 2], act),
        _mlp(rng, [n_in, 5, 4, 1], act),
    )
