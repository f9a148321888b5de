"""The training objective: residual-torque fit plus the two inertia priors, in one pass.

    loss = mean_{b,j} ((tau~_bj - tau_res_bj) / s_j)²                      fit
         - mean_{b,j} sum_k ((H~ + H_nom)_bjk² v_k + H~_bjk² a_k) / s_j²      noise correction
         + λ mean_b sum_i (H~_ii / h_i)²                                    inertia prior
         + μ mean_b (n_bᵀ H~ n_b / h_n,b)²                                  self-motion prior

The noise correction (off unless given; :func:`accel_noise_correction`) removes the
errors-in-variables pull of a noisy acceleration on the learned inertia: ``qdd`` is the
finite difference of the measured velocity, ``qdd + n`` with ``var(n_k) = v_k``, and it enters
both the DeLaN's input and, through ``tau_nom = RNEA_nom(q, qd, qdd + n)``, the target. The fit's
residual then carries ``(H~ + H_nom) n`` (and ``H~ m`` for the augmentation's ``m``, ``var(m_k) =
a_k``), whose expected square the least-squares fit lowers by shrinking ``H~`` towards
``-H_nom``. Subtracting that expectation, known in closed form because the inverse dynamics is
linear in ``qdd``, leaves a loss whose expectation is the noise-free fit (the corrected score
of measurement-error regression; Nakamura 1990, Stefanski 1989). ``fit`` in the logged terms is
the corrected fit.

``tau~`` and ``H~`` come from one evaluation of the inertia network (the factor L and its
q-Jacobian are shared). Everything after the encoder is a fixed graph of small tensors, which
is what ``torch.compile`` fuses well: on this project's 2-core CPU it runs the DeLaN's forward
and backward about twice as fast as eager mode (``bench/bench_train.py``). Compiling costs
tens of seconds once per process, so :func:`should_compile` only turns it on for runs long
enough to win it back; batches of another size (an epoch's last) run eagerly, so the
compiled graph is never rebuilt for them.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from cadelac.dynamics.delan import ResidualDeLaN

#: Full-size steps from which ``compile="auto"`` compiles: the one-off compilation (tens of
#: seconds) pays for itself only over many steps of the paper's batch.
AUTO_COMPILE_MIN_STEPS = 10_000
COMPILE_MODES = ("auto", "on", "off")


LOSS_TERMS = ("fit", "inertia_prior", "self_motion_prior")
"""The terms of the loss, in the order :func:`objective_terms` returns them."""

TRAIN_TERMS = (*LOSS_TERMS, "context_supervision")
"""What training logs and sums: :data:`LOSS_TERMS` and :func:`context_supervision_term`."""


def context_supervision_term(z: Tensor, target: Tensor | None, weight: float) -> Tensor:
    """``κ mean_b sum_{i<p} (z_bi - target_bi)²`` (a scalar), 0 without a target or weight.

    ``target`` (B, p): the standardised payload point mass the first ``p`` context entries
    are taught (:attr:`~cadelac.training.config.TrainConfig.context_supervision`). It acts on
    the encoder's output, so it stays outside the compiled graph of :class:`Objective`.
    """
    if target is None or weight <= 0.0:
        return torch.zeros((), dtype=z.dtype, device=z.device)
    return weight * (z[:, : target.shape[1]] - target).square().sum(-1).mean()


def accel_noise_correction(
    H: Tensor, h_nom: Tensor, accel_var: Tensor, aug_var: Tensor | None, scale: Tensor
) -> Tensor:
    """``mean_{b,j} sum_k ((H~ + H_nom)_bjk² v_k + H~_bjk² a_k) / s_j²`` (a scalar): the expected
    share of the normalised fit that the acceleration's noise adds (module docstring).

    Args:
        H: the learned residual inertia ``H~`` (B, nq, nq) [kg·m²].
        h_nom: the nominal inertia ``H_nom`` at the same rows (B, nq, nq) [kg·m²].
        accel_var: ``v``, the variance of the data's acceleration noise per joint (nq,)
            [rad²/s⁴]; it is in the input and the target.
        aug_var: ``a``, the variance of the augmentation's acceleration noise (nq,), which is in
            the input only, or None.
        scale: the per-joint residual scale ``s`` (nq,) [N·m].
    """
    per_row = ((H + h_nom).square() * accel_var).sum(-1)
    if aug_var is not None:
        per_row = per_row + (H.square() * aug_var).sum(-1)
    return (per_row / scale.square()).mean()


def objective_terms(
    delan: ResidualDeLaN,
    q: Tensor,
    qd: Tensor,
    qdd: Tensor,
    z: Tensor,
    tau_res: Tensor,
    scale: Tensor,
    inertia_scale: Tensor | None,
    inertia_penalty: float,
    n_dir: Tensor | None,
    h_n: Tensor | None,
    self_motion_penalty: float,
    h_nom: Tensor | None = None,
    accel_var: Tensor | None = None,
    aug_var: Tensor | None = None,
) -> Tensor:
    """The weighted terms of the loss of one batch, (3,) in :data:`LOSS_TERMS` order: the
    fit, ``λ`` times the inertia prior and ``μ`` times the self-motion prior (a prior that is
    off is 0); they sum to the loss (see the module docstring).

    Args:
        q, qd, qdd: (B, nq) [rad], [rad/s], [rad/s²]; z: context (B, nz).
        tau_res: measured residual torque (B, nq) [N·m]; scale: its per-joint scale s (nq,).
        inertia_scale: nominal inertia diagonal h (nq,) [kg·m²], or None (no inertia prior).
        n_dir, h_n: self-motion direction (B, nq) and nominal inertia along it (B,)
            [kg·m²], or None (no self-motion prior).
        h_nom, accel_var, aug_var: the nominal inertia at the rows (B, nq, nq) and the
            acceleration noise's variances of :func:`accel_noise_correction`; without
            ``h_nom`` and ``accel_var`` the fit is not corrected.
    """
    tau, H = delan.inverse_dynamics_and_inertia(q, qd, qdd, z)
    fit = ((tau - tau_res) / scale).square().mean()
    if h_nom is not None and accel_var is not None:
        fit = fit - accel_noise_correction(H, h_nom, accel_var, aug_var, scale)
    zero = torch.zeros((), dtype=fit.dtype, device=fit.device)
    inertia, along_term = zero, zero
    if inertia_scale is not None and inertia_penalty > 0.0:
        H_diag = torch.diagonal(H, dim1=-2, dim2=-1)
        inertia = inertia_penalty * (H_diag / inertia_scale).square().sum(-1).mean()
    if n_dir is not None and h_n is not None and self_motion_penalty > 0.0:
        along = torch.einsum("bi,bij,bj->b", n_dir, H, n_dir)
        along_term = self_motion_penalty * (along / h_n).square().mean()
    return torch.stack((fit, inertia, along_term))


def objective(
    delan: ResidualDeLaN,
    q: Tensor,
    qd: Tensor,
    qdd: Tensor,
    z: Tensor,
    tau_res: Tensor,
    scale: Tensor,
    inertia_scale: Tensor | None,
    inertia_penalty: float,
    n_dir: Tensor | None,
    h_n: Tensor | None,
    self_motion_penalty: float,
    h_nom: Tensor | None = None,
    accel_var: Tensor | None = None,
    aug_var: Tensor | None = None,
) -> Tensor:
    """The scalar training loss (see the module docstring) of one batch: the sum of
    :func:`objective_terms` (same arguments)."""
    return objective_terms(
        delan,
        q,
        qd,
        qdd,
        z,
        tau_res,
        scale,
        inertia_scale,
        inertia_penalty,
        n_dir,
        h_n,
        self_motion_penalty,
        h_nom,
        accel_var,
        aug_var,
    ).sum()


def should_compile(mode: str, device: torch.device, full_steps: int) -> bool:
    """Whether to compile the objective: ``on``/``off`` as said; ``auto`` when the run has
    at least :data:`AUTO_COMPILE_MIN_STEPS` full-size steps left (CPU or CUDA)."""
    if mode not in COMPILE_MODES:
        raise ValueError(f"compile must be one of {COMPILE_MODES}, got {mode!r}")
    if mode == "auto":
        return device.type in ("cpu", "cuda") and full_steps >= AUTO_COMPILE_MIN_STEPS
    return mode == "on"


class Objective:
    """:func:`objective_terms` (and their sum, :func:`objective`), compiled for batches of
    ``batch_size`` rows when ``compile``.

    A compiler failure (no C++ compiler, an unsupported backend) warns once and falls back
    to eager mode: the loss is the same, only slower.
    """

    def __init__(self, compile: bool, batch_size: int) -> None:
        self.batch_size = batch_size
        self._compiled: Callable[..., Tensor] | None = None
        if compile:
            self._compiled = torch.compile(objective_terms, dynamic=False)

    @property
    def compiled(self) -> bool:
        return self._compiled is not None

    def __call__(self, delan: ResidualDeLaN, q: Tensor, *args: Any) -> Tensor:
        """The loss (a scalar)."""
        return self.terms(delan, q, *args).sum()

    def terms(self, delan: ResidualDeLaN, q: Tensor, *args: Any) -> Tensor:
        """The loss's weighted terms, (3,) in :data:`LOSS_TERMS` order."""
        if self._compiled is not None and q.shape[0] == self.batch_size:
            try:
                return self._compiled(delan, q, *args)
            except Exception as err:  # any backend failure: run eagerly
                self._compiled = None
                warnings.warn(
                    f"torch.compile failed ({type(err).__name__}: {str(err).splitlines()[0]}); "
                    "training continues in eager mode",
                    RuntimeWarning,
                    stacklevel=2,
                )
        return objective_terms(delan, q, *args)
