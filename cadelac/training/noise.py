"""Noise augmentation of training windows (the paper's Table III variances).

Online, the controller feeds the model measured qd, finite-difference qdd and a history of
measured residual torques; the target of training, ``tau_res = tau - tau_nom``, inherits the
torque sensor's noise through tau. The variances are therefore applied as:

    qd  (DeLaN input and history)      += N(0, var_qd)
    qdd (DeLaN input)                  += N(0, var_qdd)
    tau_res (history)                  += N(0, var_tau_res)
    tau_res (target)                   += N(0, var_tau)

q is not perturbed (encoders are precise). The draws of a batch come from a generator seeded
by (seed, epoch, batch), so an interrupted and resumed run sees exactly the same noise.
"""

from __future__ import annotations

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
        nq = len(cfg.var_qd)
        zeros = torch.zeros(nq, dtype=dtype, device=device)
        self.std_history = torch.cat((zeros, self.std_qd, self.std_tau_res))  # [q, qd, tau_res]

    def __call__(self, b: WindowBatch, gen: torch.Generator) -> WindowBatch:
        if not self.enabled:
            return b

        def noise(like: Tensor, std: Tensor) -> Tensor:
            return (
                torch.randn(like.shape, generator=gen, dtype=like.dtype, device=like.device) * std
            )

        return WindowBatch(
            history=b.history + noise(b.history, self.std_history),
            q=b.q,
            qd=b.qd + noise(b.qd, self.std_qd),
            qdd=b.qdd + noise(b.qdd, self.std_qdd),
            tau_res=b.tau_res + noise(b.tau_res, self.std_tau),
        )
