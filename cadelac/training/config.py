"""Training configuration and its presets (defaults: the paper's Table III).

A config is resolved in layers: preset → ``--config FILE`` (a YAML mapping with any of the
keys below, nested ``model:`` and ``noise:``) → ``--epochs``. The resolved config is what the
run directory stores, so a run can be repeated from it alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cadelac.config import bounded, check_fields, from_mapping, merge
from cadelac.dynamics.model import ModelConfig
from cadelac.errors import ConfigError
from cadelac.io.payload_context import PAYLOAD_CONTEXT_DIM
from cadelac.training.objective import COMPILE_MODES

ACCEL_PAIRINGS: tuple[str, ...] = ("sample", "midpoint")
FROZEN_CONTEXTS: tuple[str, ...] = ("window", "episode")
"""The states the forward-difference acceleration can be fitted at
(:attr:`TrainConfig.accel_pairing`)."""

MAX_EPOCHS = 1_000_000  # a typo guard (the paper trains 3000)


@dataclass(frozen=True)
class NoiseConfig:
    """Per-joint variances of the artificial noise of the paper's Table III.

    How each is applied (see :mod:`cadelac.training.noise` for why):

    * ``var_qd`` [rad²/s²]: the DeLaN's qd input and the qd entries of the history window.
    * ``var_qdd`` [rad²/s⁴]: the DeLaN's qdd input.
    * ``var_tau`` [N²·m²]: the target tau_res = tau - tau_nom (torque-sensor noise enters the
      target one-to-one through tau).
    * ``var_tau_res`` [N²·m²]: the tau_res entries of the history window (measured online
      from noisy tau and finite-difference qdd, hence larger than ``var_tau``).

    Attributes:
        enabled: switch all noise off (e.g. for ablations).
    """

    enabled: bool = True
    var_qd: tuple[float, ...] = bounded((1e-3,) * 7, ge=0.0, le=1e4)
    var_qdd: tuple[float, ...] = bounded((0.05, 0.05, 0.15, 0.03, 0.15, 0.25, 0.65), ge=0.0, le=1e4)
    var_tau: tuple[float, ...] = bounded((0.5, 0.1, 0.5, 0.3, 0.01, 0.01, 0.01), ge=0.0, le=1e4)
    var_tau_res: tuple[float, ...] = bounded((1.0, 0.5, 1.0, 0.4, 0.02, 0.03, 0.02), ge=0.0, le=1e4)

    def __post_init__(self) -> None:
        check_fields(self)

    def check_joints(self, nq: int) -> None:
        for name in ("var_qd", "var_qdd", "var_tau", "var_tau_res"):
            if len(getattr(self, name)) != nq:
                raise ConfigError(
                    f"noise.{name} has {len(getattr(self, name))} entries, the model {nq} joints"
                )


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run.

    Attributes:
        model: network sizes.
        noise: input/target noise augmentation.
        epochs: passes over the training windows.
        batch_size: windows per Adam step.
        lr: Adam step size.
        seed: seeds the initial weights, the shuffling and the noise (per epoch and batch,
            so a resumed run draws exactly what an uninterrupted one would).
        device: ``"auto"`` (CUDA when present, else CPU), ``"cpu"`` or ``"cuda"``.
        threads: CPU threads for torch (intra-op).
        val_batch_size: windows per validation forward pass.
        max_train_windows: use at most this many training windows (0: all), for smoke runs.
        inertia_penalty: weight λ of the prior "the residual inertia is small" added to the
            loss, ``λ mean_b sum_i (H~_ii / h_i)²`` with ``h_i`` the nominal inertia diagonal
            averaged over the training configurations. 0 (the paper: no prior) by default.
            Why it exists: in the ideal world (no rotor inertia) the data barely constrain H~
            where accelerations are small, and the learned H~ on the wrist can exceed the
            joint's own inertia on the unloaded arm, which destabilises the 50 Hz MPC; the
            project used 1e-3 there (``--config deviations``). In the realistic world it
            buys nothing measurable (README, "The defaults").
        self_motion_penalty: weight μ of the physical prior "a payload adds no inertia in
            the arm's self-motion direction", ``μ mean_b (nᵀ H~ n / h_n)²`` with ``n`` the
            unit null-space direction of the EE Jacobian at the sample's q and
            ``h_n = nᵀ H n`` the nominal inertia along it
            (:meth:`cadelac.robot.NominalModel.self_motion_batch`). Why: where joints 1 and
            3 are nearly coaxial h_n is an order of magnitude smaller than elsewhere;
            learned inertia along n then outweighs the true one several times over and the
            50 Hz MPC oscillates and can diverge on joints 1/3 (measured in the ideal world;
            the project used 1.0 there, ``--config deviations``). 0 (the paper: no prior)
            by default.
        context_lead: the largest lead ``D`` [samples] between the end of the encoder's
            history and the sample whose residual the model is fitted to: each window and
            epoch draws its lead ``d`` uniformly from ``0 .. D``, so the fit is
            ``tau~(q_k, qd_k, qdd_k, z(history ending at k - d))`` against ``tau_res_k``.
            0 (the default) is the paper's loss, ``d = 0``. Why: the MPC holds ``z`` over
            its horizon (12 steps), and a context that only has to explain the step right
            after its window can carry the latest residual itself, the payload's inertial
            torque ``ΔH qdd`` included, instead of the payload (``bench/bench_inertia.py``
            measures the share of ``ΔH`` the learned ``H~`` keeps). A lead makes ``z`` hold
            for ``D`` samples, so what changes along the motion must come from ``H~``,
            ``c~`` and ``g~``. Validation always uses ``d = 0``.
        accel_pairing: the state the 50 Hz forward-difference acceleration is fitted at:
            ``"sample"`` (the paper, the default): ``tau~(q_k, qd_k, qdd_k)``;
            ``"midpoint"``: the step's mean state, ``tau~(q̄_k, q̇̄_k, qdd_k)`` against
            ``tau_k - RNEA_nom(q̄_k, q̇̄_k, qdd_k)`` (:mod:`cadelac.training.data`), where the
            forward difference, the step's mean acceleration, is second-order accurate. Why:
            with the payload given as the context, the learned inertia's error falls from
            0.74 to 0.67 that way (``bench/bench_oracle_context.py --accel midpoint``), as
            much as the simulator's exact acceleration buys (README, "Where the inertia is
            lost"); jointly trained at the demo's size, three seeds showed no closed-loop
            effect (README, "Training"). Training and validation both.
        context_supervision: weight ``κ`` of a term that teaches the encoder what the payload
            is, ``κ mean_b sum_{i<4} (z_bi - p_bi)²``, with ``p_b`` the standardised payload
            point mass ``(m, m c)`` of the window's episode (:mod:`cadelac.training.data`):
            the first four context entries are made to *be* the payload, the others stay
            free. 0 (the paper: the context is learned from the torques alone) by default.
            Why: with the payload given as the context the residual keeps 1.4–9.5 times the
            share of its inertia per joint that it keeps through the jointly trained encoder
            (``bench/bench_oracle_context.py``); this asks the encoder to recover the payload
            from its history, a student of that privileged information in the spirit of RMA's
            adaptation module (Kumar et al., 2021). Measured at the demo's size (README,
            "Teaching the encoder the payload"): κ = 1 keeps up to 8 times the share on joint
            1 and 1.2–3.2 times on the wrist (κ = 0.1 up to twice), still ≤ 0.82, narrows
            the figure eight's seed spread, and costs 1.6–5.6 times the validation torque
            error and half again to twice the chirp and pick-place error, so 0 stays the
            default. Needs ``model.nz >= 4`` and a
            dataset that knows its payloads (a simulated one); nothing changes online.
        context_supervision_epochs: the context supervision acts in the first this many
            epochs only, and the loss is the paper's after them (a curriculum: the residual
            first learns to read the payload from the context, then the context is free to
            carry the rest); 0 (the default), or as many as ``epochs``: every epoch.
            Measured at the demo's size (README, "Teaching the encoder the payload"): joints
            1–3's share falls back towards the free context's once the term is gone, the
            wrist's and joint 4's less so, and the fit, chirp and the share trade as at a
            constant κ; no setting met the inertia goal.
        detach_context: the fit's gradient stops at the context: the encoder learns from
            :attr:`context_supervision` alone, a pure estimator of the payload from its history
            (as RMA's adaptation module is trained, Kumar et al., 2021), and the residual DeLaN
            fits the torques on its estimate. False (the paper: the fit trains the encoder) by
            default. Why: a context the fit also trains carries the latest residual; measured
            on 1000 payloads, the taught entries of a jointly trained run move with the current
            acceleration of joints 2 and 4 (correlation -0.16 and 0.19 within an episode), and a
            fresh DeLaN fitted on that context keeps as little of those joints' inertia as the
            jointly trained one (README, "Teaching the encoder the payload"). Needs
            ``context_supervision > 0`` and ``model.nz`` = 4 (untaught entries would learn
            nothing); with ``context_supervision_epochs`` the encoder stops learning after them
            and the DeLaN trains on (a two-stage schedule in one run).
        accel_noise_correction: subtract from the fit the share the acceleration's noise is
            expected to add (:func:`cadelac.training.objective.accel_noise_correction`), in
            training and validation. The dataset's ``qdd`` is the forward difference of the
            measured velocity; its noise is in the DeLaN's input and, through
            ``RNEA_nom(q, qd, qdd)``, in the target, and least squares answers it by
            shrinking the learned inertia towards ``-H_nom``: by ``H_nom,ii var(n) /
            var(qdd)``, of the order of the payload's own inertia on joints 1, 2 and 4
            (``bench/bench_accel_bias.py``; README, "The acceleration's noise"). The
            correction, exact in expectation because the inverse dynamics is linear in
            ``qdd``, covers the data's noise (``accel_noise_var``) and the augmentation's
            ``noise.var_qdd``. False (the paper's plain least squares) by default.
        accel_noise_var: the variance of the noise in the dataset's ``qdd`` per joint
            [rad²/s⁴], one value per joint; empty (the default) takes it from the
            collection's recorded velocity noise, ``2 σ_qd² / dt²``
            (:func:`cadelac.training.data.accel_noise_variance`). Only read with
            ``accel_noise_correction``.
        encoder_from: a run directory whose best checkpoint's history encoder (its weights and
            its input normalisation) starts this run's encoder; empty (the default): a fresh
            encoder, as the paper. The encoder's sizes (``model.nz``, ``n_history``,
            ``lstm_hidden``, ``lstm_layers``) and the run's robot and world must match. With
            :attr:`freeze_encoder` it is the second stage of a two-stage schedule: a context
            learned first (e.g. taught the payload, ``context_supervision``), then a fresh
            residual DeLaN fitted on it; without, a warm start of the encoder.
        freeze_encoder: keep the encoder from :attr:`encoder_from` fixed and train only the
            residual DeLaN (Adam over its parameters; the context is computed without a
            graph). Why it exists: to tell what the encoder's context costs from what training
            both at once does, and to fit a residual on a context learned apart. Measured on
            1000 payloads, a fresh DeLaN fitted on a jointly trained run's frozen context keeps
            about the share of the payload's inertia that run keeps (README, "Teaching the
            encoder the payload"). False by default. Needs
            :attr:`encoder_from`; refused with ``context_supervision`` (nothing would reach
            the encoder).
        frozen_context: with :attr:`freeze_encoder`, the context the DeLaN is fitted on:
            ``"window"`` (the default) each window's own, as online; ``"episode"`` the mean
            of the frozen encoder's context over the training episode the window belongs to
            (from the clean histories, computed once). Validation always uses each window's
            own. Why: the encoder's estimate moves along the motion with the acceleration it
            reads from its history (correlation 0.18 with joint 4's within an episode on 1000
            payloads), and a DeLaN fitted on that moving context explains part of the inertial
            torque through it instead of through ``H~`` (README, "Teaching the encoder the
            payload"); the episode's mean keeps the estimate's error per payload but not its
            motion. Like the payload labels of ``context_supervision``, it is privileged
            information of the training data only.
        compile: ``torch.compile`` the loss after the encoder: ``"on"``, ``"off"`` or
            ``"auto"`` (on for runs of at least
            :data:`~cadelac.training.objective.AUTO_COMPILE_MIN_STEPS` full batches, where
            the one-off compilation pays for itself).
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    epochs: int = bounded(3000, ge=1, le=MAX_EPOCHS)
    batch_size: int = bounded(1024, ge=1, le=1 << 20)
    lr: float = bounded(5e-4, gt=0.0, le=1.0)
    seed: int = bounded(0, ge=0)
    device: str = "auto"
    threads: int = bounded(2, ge=1, le=1024)
    val_batch_size: int = bounded(8192, ge=1, le=1 << 24)
    max_train_windows: int = bounded(0, ge=0)
    inertia_penalty: float = bounded(0.0, ge=0.0, le=1e6)
    self_motion_penalty: float = bounded(0.0, ge=0.0, le=1e6)
    context_lead: int = bounded(0, ge=0, le=100_000)
    accel_pairing: str = "sample"
    context_supervision: float = bounded(0.0, ge=0.0, le=1e6)
    context_supervision_epochs: int = bounded(0, ge=0, le=MAX_EPOCHS)
    detach_context: bool = False
    accel_noise_correction: bool = False
    accel_noise_var: tuple[float, ...] = bounded((), ge=0.0, le=1e6)
    encoder_from: str = ""
    freeze_encoder: bool = False
    frozen_context: str = "window"
    compile: str = "auto"

    def __post_init__(self) -> None:
        check_fields(self)
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"device must be 'auto', 'cpu' or 'cuda', got {self.device!r}")
        if self.accel_pairing not in ACCEL_PAIRINGS:
            raise ConfigError(
                f"accel_pairing must be one of {ACCEL_PAIRINGS}, got {self.accel_pairing!r}"
            )
        if self.context_supervision > 0.0 and self.model.nz < PAYLOAD_CONTEXT_DIM:
            raise ConfigError(
                f"context_supervision needs model.nz >= {PAYLOAD_CONTEXT_DIM} (the payload's "
                f"mass and first moment), got model.nz = {self.model.nz}"
            )
        if self.context_supervision_epochs > 0 and self.context_supervision == 0.0:
            raise ConfigError(
                "context_supervision_epochs limits the context supervision to the first epochs; "
                "set context_supervision > 0 with it"
            )
        if self.detach_context and (
            self.context_supervision == 0.0 or self.model.nz != PAYLOAD_CONTEXT_DIM
        ):
            raise ConfigError(
                "detach_context trains the encoder by the context supervision alone: it needs "
                f"context_supervision > 0 and model.nz = {PAYLOAD_CONTEXT_DIM} (got "
                f"{self.context_supervision} and {self.model.nz})"
            )
        if self.compile not in COMPILE_MODES:
            raise ConfigError(f"compile must be one of {COMPILE_MODES}, got {self.compile!r}")
        if self.accel_noise_var and len(self.accel_noise_var) != self.model.nq:
            raise ConfigError(
                f"accel_noise_var needs one value per joint ({self.model.nq}), got "
                f"{len(self.accel_noise_var)}: {list(self.accel_noise_var)}"
            )
        if self.accel_noise_var and not self.accel_noise_correction:
            raise ConfigError(
                "accel_noise_var is the variance the acceleration noise correction subtracts; "
                "set accel_noise_correction: true with it"
            )
        if self.freeze_encoder and not self.encoder_from:
            raise ConfigError(
                "freeze_encoder keeps a trained encoder fixed; name the run it comes from with "
                "encoder_from"
            )
        if self.freeze_encoder and self.context_supervision > 0.0:
            raise ConfigError(
                "context_supervision teaches the encoder, which freeze_encoder keeps fixed; "
                "set context_supervision: 0 (the taught entries come from encoder_from's run)"
            )
        if self.frozen_context not in FROZEN_CONTEXTS:
            raise ConfigError(
                f"frozen_context must be one of {FROZEN_CONTEXTS}, got {self.frozen_context!r}"
            )
        if self.frozen_context != "window" and not self.freeze_encoder:
            raise ConfigError(
                "frozen_context averages a frozen encoder's context; set freeze_encoder: true "
                "(and encoder_from) with it"
            )
        self.noise.check_joints(self.model.nq)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        d["accel_noise_var"] = list(self.accel_noise_var)
        d["noise"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["noise"].items()}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Build and validate from nested plain data; unknown keys are refused."""
        return from_mapping(cls, d, "train")


PRESETS: dict[str, dict[str, Any]] = {
    # The paper's Table III: 3000 epochs of batch 1024 at lr 5e-4 (GPU-sized).
    "paper": {"epochs": 3000},
    # CPU-sized: the paper's architecture and noise in minutes on a laptop-class CPU. A larger
    # step compensates for the ~100x fewer updates than the paper's schedule; 120 epochs,
    # not 40: at 40 the model is under-trained (bench/bench_delan_accuracy.py compares).
    "quick": {"epochs": 120, "lr": 3e-3},
    # Seconds: CI smoke runs of the CLI and the demo.
    "smoke": {"epochs": 2, "max_train_windows": 4096},
}


merge_config = merge  # the name the training code has used


def resolve_config(
    preset: str = "paper", overrides: dict[str, Any] | None = None, epochs: int | None = None
) -> TrainConfig:
    """Preset, then a mapping of overrides (e.g. a YAML file), then ``epochs``.

    Raises:
        ConfigError: unknown preset or keys, invalid values.
    """
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    d = merge_config(TrainConfig().to_dict(), PRESETS[preset])
    d = merge_config(d, dict(overrides or {}))
    if epochs is not None:
        d["epochs"] = epochs
    return TrainConfig.from_dict(d)
