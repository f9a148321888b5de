"""Noise augmentation of training windows (the paper's Table III variances).

Online, the controller feeds the model measured qd, finite-difference qdd and a history of
measured residual torques; the target of training, ``tau_res = tau - tau_nom``, inherits the
torque sensor's noise through tau. The variances are therefore applied as:

    qd  (DeLaN input and history)      += N(0, var_qd)          per sample, once per epoch
    tau_res (history)                  += N(0, var_tau_res)     per sample, once per epoch
    qdd (DeLaN input)                  += N(0, var_qdd)         per window
    tau_res (target)                   += N(0, var_tau)         per window

q is not perturbed (encoders are precise). The measured signals (qd, and the residual torque
the history holds) are perturbed once per *sample* and epoch (:meth:`noisy_features`), as a
sensor would: every window that contains a sample sees the same noisy value, as the 15
consecutive histories the controller builds online do. That is also 15x fewer draws than
noise per window, a noticeable share of a training step. The draws come from
generators seeded by (seed, epoch) and (seed, epoch, batch), so an interrupted and resumed
run sees exactly the same noise.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from cadelac.training.config import NoiseConfig
from cadelac.training.data import WindowBatch


class NoiseAugmenter:
    """Adds the configured Gaussian noise to a :class:`WindowBatch`."""

    def __init__(self, cfg: NoiseConfig, device: torch.device, dtype: torch.dtype) -> None:
        self.enabled = cfg.enabled

        def std(v: tuple[float, ...]) -> Tensor:
            return torch.tensor(v, dtype=dtype, device=device).sqrt()

        self.std_qd, self.std_qdd = std(cfg.var_qd), std(cfg.var_qdd)
        self.std_tau, self.std_tau_res = std(cfg.var_tau), std(cfg.var_tau_res)

    def _noise(self, shape: tuple[int, ...], std: Tensor, gen: torch.Generator) -> Tensor:
        return torch.randn(shape, generator=gen, dtype=std.dtype, device=std.device) * std

    def noisy_features(self, features: Tensor, gen: torch.Generator) -> Tensor:
        """Sample rows ``[q, qd, tau_res]`` (N, 3 nq) with measurement noise on qd and
        tau_res: the table an epoch's histories and DeLaN qd inputs are gathered from."""
        if not self.enabled:
            return features
        nq = self.std_qd.numel()
        n = features.shape[0]
        return torch.cat(
            (
                features[:, :nq],
                features[:, nq : 2 * nq] + self._noise((n, nq), self.std_qd, gen),
                features[:, 2 * nq :] + self._noise((n, nq), self.std_tau_res, gen),
            ),
            dim=1,
        )

    def __call__(self, b: WindowBatch, gen: torch.Generator) -> WindowBatch:
        """The per-window noise: qdd (DeLaN input) and the target residual torque."""
        if not self.enabled:
            return b
        return dataclasses.replace(
            b,
            qdd=b.qdd + self._noise(tuple(b.qdd.shape), self.std_qdd, gen),
            tau_res=b.tau_res + self._noise(tuple(b.tau_res.shape), self.std_tau, gen),
        )
