"""Joint training of the history encoder and the residual DeLaN (the paper's Algorithm 1).

    z = E(history),   loss = mean_{b, j} ((f~^-1(q, qd, qdd; z)_j - tau_res_j) / s_j)² + priors

with ``s_j`` the per-joint RMS of the training residual torque, so that the wrist joints
(residuals of 0.1 N·m) weigh as much as the shoulder (tens of N·m). Adam, one step per batch,
validation on the held-out environments after every epoch. The loss and its two inertia
priors are :mod:`cadelac.training.objective`.

Reliability:

* every epoch ends with a checkpoint (``last``; ``best`` when the validation loss improved),
  holding the model, Adam's state and the position in the schedule;
* shuffling and noise are drawn from generators seeded by (seed, epoch, batch), so
  ``--resume`` from any checkpoint, even one written mid-epoch by Ctrl-C, continues with
  exactly the draws of an uninterrupted run;
* a NaN/inf loss stops the run with :class:`TrainingDivergedError`, without overwriting the
  checkpoints already saved;
* Ctrl-C (SIGINT) or SIGTERM finishes the current batch, saves a checkpoint and raises
  ``KeyboardInterrupt``;
* a kill at any point loses at most the work since the last checkpoint: each checkpoint
  carries its epoch's ``metrics.csv`` row, which a resume restores if the kill came between
  the two; a run killed before its first checkpoint can be resumed or started again in the
  same directory; a refused resume (other config or data) changes nothing on disk.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from cadelac.dynamics.model import ContextualDeLaN
from cadelac.dynamics.runtime import MODEL_KEY
from cadelac.errors import CadelacError, ConfigError, RunDirError
from cadelac.io import dataset_fingerprint, validate_dataset
from cadelac.io.atomic import atomic_path
from cadelac.io.payload_context import STANDARDISATION_KEY, PayloadStandardisation
from cadelac.io.rundir import TRAIN_RESULTS_FILE, RunDir, diff_configs, is_untrained
from cadelac.procs import terminate_as_interrupt
from cadelac.training.config import TrainConfig
from cadelac.training.data import (
    TrainingData,
    WindowSet,
    accel_noise_variance,
    load_training_data,
)
from cadelac.training.noise import NoiseAugmenter
from cadelac.training.objective import (
    TRAIN_TERMS,
    Objective,
    accel_noise_correction,
    context_supervision_term,
    should_compile,
)

RESULTS_FILE = TRAIN_RESULTS_FILE
LOSS_CURVE_FILE = "loss_curve.png"
# Config keys that may change when a run is resumed (extending the schedule, other hardware).
RESUMABLE_KEYS = frozenset({"epochs", "device", "threads", "val_batch_size", "compile"})


class TrainingDivergedError(CadelacError):
    """The loss became NaN or infinite; the checkpoints already saved are kept."""


@dataclass(frozen=True)
class EpochStats:
    """What one epoch produced (one row of ``metrics.csv``)."""

    epoch: int  # 1-based count of completed epochs
    train_loss: float  # mean normalised loss over the epoch's batches (with noise)
    val_loss: float  # normalised loss on the validation envs (no noise)
    val_rmse: tuple[float, ...]  # per-joint residual-torque RMSE on validation [N·m]
    samples_per_s: float
    seconds: float
    best: bool
    # The mean weighted loss terms over the epoch's batches, TRAIN_TERMS order (their sum is
    # train_loss up to round-off; a resumed epoch's mean covers the batches since the resume
    # when the checkpoint predates the terms).
    train_terms: tuple[float, ...] = ()


@dataclass(frozen=True)
class TrainResult:
    """The outcome of a run, also written as ``train_results.json``."""

    run_dir: Path
    epochs: int
    best_epoch: int
    best_val_loss: float
    joint_names: tuple[str, ...]
    val_rmse_model: tuple[float, ...]  # [N·m], best checkpoint, validation envs
    val_rmse_nominal: tuple[float, ...]  # [N·m], the nominal model predicts tau_res = 0
    samples_per_s: float
    device: str
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def rmse_ratio(self) -> tuple[float, ...]:
        return tuple(
            m / n if n > 0 else float("nan")
            for m, n in zip(self.val_rmse_model, self.val_rmse_nominal, strict=True)
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "run_dir": str(self.run_dir),
            "epochs": self.epochs,
            "best_epoch": self.best_epoch,
            "best_val_loss": self.best_val_loss,
            "joint_names": list(self.joint_names),
            "val_rmse_model": list(self.val_rmse_model),
            "val_rmse_nominal": list(self.val_rmse_nominal),
            "rmse_ratio": list(self.rmse_ratio),
            "samples_per_s": self.samples_per_s,
            "device": self.device,
            **self.extra,
        }


class TrainCallbacks(Protocol):
    """Progress reporting (the CLI renders it; the library prints nothing)."""

    def on_start(self, epochs: int, start_epoch: int, batches_per_epoch: int) -> None: ...

    def on_batch(self, epoch: int, batch: int, loss: float, samples_per_s: float) -> None: ...

    def on_epoch(self, stats: EpochStats) -> None: ...


def resolve_device(name: str) -> torch.device:
    """``"auto"``: CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' requested but no CUDA device is available")
    return torch.device(name)


def stream_seed(seed: int, epoch: int, batch: int = -1) -> int:
    """A seed for the draws of (epoch, batch); distinct streams for distinct triples."""
    x = (seed * 0x9E3779B1 + (epoch + 1) * 0x85EBCA77 + (batch + 2) * 0xC2B2AE3D) & (2**63 - 1)
    return x ^ (x >> 29)


@torch.no_grad()
def evaluate(
    model: ContextualDeLaN,
    windows: WindowSet,
    batch_size: int,
    accel_var: Tensor | None = None,
) -> tuple[float, Tensor]:
    """Normalised loss and per-joint RMSE (nq,) [N·m] over all windows, without noise.

    With ``accel_var`` (and the windows' ``h_nom``) the loss is the fit corrected for the
    data's acceleration noise, as training's
    (:func:`~cadelac.training.objective.accel_noise_correction`); the RMSE is the raw one.
    """
    model.eval()
    sq = torch.zeros(windows.nq, dtype=torch.float64, device=windows.targets.device)
    correction = 0.0
    for a in range(0, len(windows), batch_size):
        b = windows.batch(windows.targets[a : a + batch_size])
        z = model.encode(b.history)
        if accel_var is not None and b.h_nom is not None:
            tau, H = model.delan.inverse_dynamics_and_inertia(b.q, b.qd, b.qdd, z)
            share = accel_noise_correction(H, b.h_nom, accel_var, None, model.tau_res_scale)
            correction += float(share) * b.q.shape[0]
        else:
            tau = model.delan(b.q, b.qd, b.qdd, z)
        sq += (tau - b.tau_res).double().square().sum(0)
    model.train()
    n = max(len(windows), 1)
    mse = sq / n
    loss = float((mse / model.tau_res_scale.double().square()).mean()) - correction / n
    return loss, mse.sqrt().cpu()


@torch.no_grad()
def context_rmse(model: ContextualDeLaN, windows: WindowSet, batch_size: int) -> list[float]:
    """RMSE of the taught context entries against the payload, per entry ``(m, m c_x, m c_y,
    m c_z)``, in standard deviations of the training payloads, without noise; empty when the
    windows carry no payload (``context_supervision`` off). What guessing the training mean
    scores on the same windows is :func:`context_mean_guess_rmse` (1 on the training split,
    not on a handful of validation payloads)."""
    if windows.context_target is None:
        return []
    model.eval()
    p = windows.context_target.shape[1]
    sq = torch.zeros(p, dtype=torch.float64, device=windows.targets.device)
    for a in range(0, len(windows), batch_size):
        b = windows.batch(windows.targets[a : a + batch_size])
        assert b.context_target is not None
        sq += (model.encode(b.history)[:, :p] - b.context_target).double().square().sum(0)
    model.train()
    return [float(x) for x in (sq / max(len(windows), 1)).sqrt().cpu()]


@torch.no_grad()
def episode_contexts(model: ContextualDeLaN, windows: WindowSet, batch_size: int) -> Tensor:
    """Per row (N, nz): the mean of the encoder's context over the target rows of the row's
    episode, from the clean histories (zero on rows of no episode with a target)."""
    model.eval()
    rows = windows.targets
    episode = torch.unique(windows.starts.index_select(0, rows), return_inverse=True)[1]
    n_episodes = int(episode.max()) + 1 if rows.numel() else 0
    nz = model.config.nz
    sums = torch.zeros(n_episodes, nz, dtype=torch.float64, device=rows.device)
    for a in range(0, rows.numel(), batch_size):
        z = model.encode(windows.batch(rows[a : a + batch_size]).history).double()
        sums.index_add_(0, episode[a : a + batch_size], z)
    counts = torch.bincount(episode, minlength=n_episodes).unsqueeze(1).double()
    out = torch.zeros(windows.features.shape[0], nz, device=rows.device)
    out[rows] = (sums / counts.clamp(min=1)).float().index_select(0, episode)
    model.train()
    return out


def supervision_weight(config: TrainConfig, epoch: int) -> float:
    """The context supervision's weight ``κ`` in (0-based) ``epoch``:
    :attr:`~TrainConfig.context_supervision` in the first
    :attr:`~TrainConfig.context_supervision_epochs` epochs (every epoch where that is 0), 0
    after them."""
    n = config.context_supervision_epochs
    return config.context_supervision if n == 0 or epoch < n else 0.0


def context_mean_guess_rmse(windows: WindowSet) -> list[float]:
    """The :func:`context_rmse` of a context that always says the training payloads' mean:
    ``sqrt(mean_k p_k²)`` over the windows' target rows, per entry (standardised units);
    empty without payloads. The baseline ``val_context_rmse`` is read against."""
    if windows.context_target is None:
        return []
    p = windows.context_target[windows.targets].double()
    return [float(x) for x in p.square().mean(0).sqrt().cpu()]


def nominal_rmse(windows: WindowSet) -> Tensor:
    """Per-joint RMSE (nq,) [N·m] of the nominal model, which predicts zero residual."""
    return windows.target_rms().double().cpu()


@contextlib.contextmanager
def _sigint_flag() -> Iterator[list[bool]]:
    """Turn SIGINT and SIGTERM into a flag checked between batches (a half-applied Adam
    step is never saved, and SIGTERM stops as cleanly as Ctrl-C); outside the main thread
    nothing is installed."""
    flag = [False]

    def handler(signum: int, frame: object) -> None:
        flag[0] = True

    try:
        previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread
        yield flag
        return
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _state(
    model: ContextualDeLaN,
    opt: torch.optim.Optimizer,
    epoch: int,
    batch: int,
    best: tuple[float, int],
    partial: tuple[float, int],
    config: TrainConfig,
    metrics_row: dict[str, Any] | None,
    partial_terms: tuple[list[float], int] | None = None,
) -> dict[str, Any]:
    return {
        MODEL_KEY: model.to_payload(),
        "optimizer": opt.state_dict(),
        "epoch": epoch,  # completed epochs
        "batch": batch,  # next batch of epoch `epoch` (0 at an epoch boundary)
        "best_val_loss": best[0],
        "best_epoch": best[1],
        "partial_loss_sum": partial[0],
        "partial_batches": partial[1],
        # The loss terms' sums over the same batches (TRAIN_TERMS order) and their count.
        "partial_terms": list(partial_terms[0]) if partial_terms else [0.0] * len(TRAIN_TERMS),
        "partial_term_batches": partial_terms[1] if partial_terms else 0,
        "train_config": config.to_dict(),
        # The metrics.csv row of epoch `epoch`, restored on resume if a kill took it.
        "metrics_row": metrics_row,
    }


def _open_run(
    run: Path, config: TrainConfig, resume: bool, extra: dict[str, Any]
) -> tuple[RunDir, dict[str, Any] | None]:
    """The run directory and, when resuming, the checkpoint to continue from.

    A run stopped before its first checkpoint (:func:`is_untrained`) has nothing to resume:
    with ``resume`` it starts over from its stored config (the caller read it), without it
    a fresh run reuses the directory. A resume is recorded in ``meta.json`` only once it is
    accepted, so a refused one changes nothing.
    """
    if not resume or is_untrained(run):
        if resume and not (run / "config.yaml").is_file():
            raise RunDirError(
                f"{run} holds no checkpoint and no config.yaml (a run stopped before training "
                "began): there is nothing to resume; start it again without --resume, with "
                "the same --run"
            )
        return RunDir.create(run, config.to_dict(), seed=config.seed, extra=extra), None
    rd = RunDir.open(run)
    stored = rd.stored_config()
    # Keys added to TrainConfig since the run was stored take their defaults; a stored
    # config that no longer validates is compared as it is (the difference is named below).
    with contextlib.suppress(ConfigError):
        stored = TrainConfig.from_dict(stored).to_dict()
    differ = [k for k in diff_configs(stored, config.to_dict()) if k not in RESUMABLE_KEYS]
    if differ:
        raise ConfigError(
            f"cannot resume {run}: the config differs from the stored one in {', '.join(differ)} "
            f"(only {', '.join(sorted(RESUMABLE_KEYS))} may change)"
        )
    stored_extra = rd.meta().get("extra")
    stored_fp = stored_extra.get("dataset_fingerprint") if isinstance(stored_extra, dict) else None
    if stored_fp is not None and stored_fp != extra["dataset_fingerprint"]:
        raise ConfigError(
            f"cannot resume {run}: it was trained on another dataset (fingerprint differs)"
        )
    rd.repair_links()
    state = rd.load_checkpoint("last")
    rd.repair_links(best_epoch=int(state.get("best_epoch", 0)))
    rd.reconcile_metrics(int(state["epoch"]), state.get("metrics_row"))
    rd.record_resume(seed=config.seed, extra=extra)
    return rd, state


def train(
    data_path: str | os.PathLike[str],
    run: str | os.PathLike[str],
    config: TrainConfig,
    *,
    resume: bool = False,
    callbacks: TrainCallbacks | None = None,
) -> TrainResult:
    """Train a context-aware residual DeLaN on ``data_path`` into the run directory ``run``.

    SIGTERM is handled like Ctrl-C throughout (see the module docstring).

    Raises:
        RunDirError: ``run`` holds a run (without ``resume``) or is not one (with it).
        DatasetError: the dataset does not fit the model (joints, schema, split).
        ConfigError: a resumed run with a different config or dataset.
        TrainingDivergedError: NaN/inf loss.
        KeyboardInterrupt: after saving a checkpoint on Ctrl-C or SIGTERM.
    """
    with terminate_as_interrupt():
        return _train(data_path, run, config, resume=resume, callbacks=callbacks)


# The encoder's sizes a run given ``encoder_from`` must share with its source.
ENCODER_KEYS = ("nq", "nz", "n_history", "lstm_hidden", "lstm_layers")


@dataclass(frozen=True)
class EncoderSource:
    """The trained encoder ``encoder_from`` names: its weights and what its context means."""

    path: Path
    state: dict[str, Tensor]
    best_epoch: int
    standardisation: PayloadStandardisation | None  # the taught entries' meaning, if taught


def encoder_source(config: TrainConfig, robot: str, world: str) -> EncoderSource:
    """Load and check ``config.encoder_from``'s best encoder against this run's model, robot
    and world.

    Raises:
        RunDirError: not a run directory, or no readable best checkpoint.
        ConfigError: other encoder sizes, another robot or another world.
    """
    path = Path(config.encoder_from).expanduser()
    rd = RunDir.open(path)
    state = rd.load_checkpoint("best")  # weights_only=True inside
    source = ContextualDeLaN.from_payload(state[MODEL_KEY])
    theirs, ours = source.config.to_dict(), config.model.to_dict()
    differ = [k for k in ENCODER_KEYS if theirs[k] != ours[k]]
    if differ:
        detail = ", ".join(f"model.{k} {theirs[k]} there, {ours[k]} here" for k in differ)
        raise ConfigError(f"encoder_from {path}: its encoder does not fit this model ({detail})")
    extra = rd.meta().get("extra")
    extra = extra if isinstance(extra, dict) else {}
    for key, here in (("robot", robot), ("world", world)):
        there = extra.get(key)
        if there is not None and there != here:
            raise ConfigError(
                f"encoder_from {path} was trained for {key} {there!r}, this data is {here!r}"
            )
    try:  # a run taught the payload records what its first context entries stand for
        standardisation: PayloadStandardisation | None = PayloadStandardisation.from_run(path)
    except ConfigError:
        standardisation = None
    encoder = {
        k.removeprefix("encoder."): v
        for k, v in source.state_dict().items()
        if k.startswith("encoder.")
    }
    return EncoderSource(path.resolve(), encoder, int(state["best_epoch"]), standardisation)


def _train(
    data_path: str | os.PathLike[str],
    run: str | os.PathLike[str],
    config: TrainConfig,
    *,
    resume: bool,
    callbacks: TrainCallbacks | None,
) -> TrainResult:
    run = Path(run)
    device = resolve_device(config.device)
    if device.type == "cpu":
        torch.set_num_threads(config.threads)
    mc = config.model
    data: TrainingData = load_training_data(
        data_path,
        mc.nq,
        mc.n_history,
        config.accel_pairing,
        payload_context=config.context_supervision > 0.0,
        nominal_inertia=config.accel_noise_correction,
    )
    data_attrs = validate_dataset(data_path)
    # before the run directory is touched: a dataset without its sensor noise is refused here
    accel_var, aug_var = _accel_noise_variances(config, data_path, device)
    # The source encoder is checked before the run directory is touched; a resume's model
    # comes from its own checkpoint, so it needs the source only for its standardisation.
    fresh = not resume or is_untrained(run)
    source = (
        encoder_source(config, data_attrs.robot, data_attrs.world)
        if config.encoder_from and fresh
        else None
    )
    extra = {
        "dataset": str(Path(data_path).resolve()),
        "dataset_fingerprint": dataset_fingerprint(data_path),
        # Deploy refuses a run trained for another arm; eval refuses the data's seed.
        "robot": data_attrs.robot,
        "dataset_seed": data_attrs.seed,
        # The nominal model the residual is relative to (rotor inertia in "realistic").
        "world": data_attrs.world,
        "train_envs": list(data.train_envs),
        "val_envs": list(data.val_envs),
        "device": str(device),
    }
    if source is not None:
        extra["encoder_from"] = {"run": str(source.path), "best_epoch": source.best_epoch}
    rd, state = _open_run(run, config, resume, extra)

    torch.manual_seed(config.seed)
    model = ContextualDeLaN(mc)
    inertia_scale = _nominal_inertia_scale(data_attrs.robot, data_attrs.world, data.train, device)
    self_motion = (
        _self_motion_table(data_attrs.robot, data_attrs.world, data.train, device)
        if config.self_motion_penalty > 0.0
        else None
    )
    mean, std = data.train.history_statistics()
    model.fit_normalization(mean, std, data.train.target_rms())
    if source is not None:  # the source's weights and input normalisation replace the fresh
        model.encoder.load_state_dict(source.state)
    if config.freeze_encoder:
        model.encoder.requires_grad_(False)
    train_set = (
        data.train.subset(config.max_train_windows) if config.max_train_windows else data.train
    )
    train_set, val_set = train_set.to(device), data.val.to(device)
    model.to(device)
    # fused: one kernel over all parameter tensors instead of a per-tensor loop, a large
    # share of a CPU step of the paper model (bench/bench_train.py times the step).
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trainable, lr=config.lr, fused=True)
    start_epoch, start_batch = 0, 0
    best = (math.inf, 0)
    partial = (0.0, 0)
    partial_terms: tuple[list[float], int] = ([0.0] * len(TRAIN_TERMS), 0)
    last_row: dict[str, Any] | None = None
    if state is not None:
        model.load_state_dict(ContextualDeLaN.from_payload(state[MODEL_KEY]).state_dict())
        opt.load_state_dict(state["optimizer"])
        start_epoch, start_batch = int(state["epoch"]), int(state["batch"])
        best = (float(state["best_val_loss"]), int(state["best_epoch"]))
        partial = (float(state["partial_loss_sum"]), int(state["partial_batches"]))
        if "partial_terms" in state:  # checkpoints from before the per-term losses lack it
            sums = [float(x) for x in state["partial_terms"]]
            partial_terms = (
                # a checkpoint from before context_supervision holds one term fewer (0 then)
                sums + [0.0] * (len(TRAIN_TERMS) - len(sums)),
                int(state["partial_term_batches"]),
            )
        last_row = state.get("metrics_row")
    # The frozen encoder's context per training episode, where the DeLaN is fitted on it
    # (after a resume's checkpoint is loaded: its encoder is the source's).
    contexts = (
        episode_contexts(model, train_set, config.val_batch_size)
        if config.frozen_context == "episode"
        else None
    )

    augment = NoiseAugmenter(config.noise, device, torch.float32)
    n, B = len(train_set), config.batch_size
    n_batches = math.ceil(n / B)
    noise_gen = torch.Generator(device=device)
    full_steps = (config.epochs - start_epoch) * (n // B) - start_batch
    loss_fn = Objective(should_compile(config.compile, device, full_steps), B)
    if callbacks:
        callbacks.on_start(config.epochs, start_epoch, n_batches)
    rates: list[float] = []
    with _sigint_flag() as stop:
        for epoch in range(start_epoch, config.epochs):
            t0 = time.perf_counter()
            perm = torch.randperm(
                n, generator=torch.Generator().manual_seed(stream_seed(config.seed, epoch))
            )
            rows_all = train_set.targets[perm.to(device)]
            noise_gen.manual_seed(stream_seed(config.seed, epoch, -2))
            measured = augment.noisy_features(train_set.features, noise_gen)
            # The DeLaN's own state rows, where they are not the history's (accel_pairing),
            # get their own sensor noise; the default pairing draws nothing more.
            measured_state = (
                None
                if train_set.state is None
                else augment.noisy_features(train_set.state, noise_gen)
            )
            loss_sum, done = partial if epoch == start_epoch else (0.0, 0)
            term_sums, term_done = (
                (list(partial_terms[0]), partial_terms[1])
                if epoch == start_epoch
                else ([0.0] * len(TRAIN_TERMS), 0)
            )
            first = start_batch if epoch == start_epoch else 0
            samples = 0
            for b in range(first, n_batches):
                noise_gen.manual_seed(stream_seed(config.seed, epoch, b))
                rows = rows_all[b * B : (b + 1) * B]
                lead = _draw_lead(config, epoch, b, rows)
                batch = augment(train_set.batch(rows, measured, lead, measured_state), noise_gen)
                opt.zero_grad(set_to_none=True)
                if contexts is not None:
                    z = contexts.index_select(0, rows)
                else:
                    with torch.set_grad_enabled(not config.freeze_encoder):
                        z = model.encode(batch.history)
                terms = loss_fn.terms(
                    model.delan,
                    batch.q,
                    batch.qd,
                    batch.qdd,
                    z.detach() if config.detach_context else z,
                    batch.tau_res,
                    model.tau_res_scale,
                    inertia_scale,
                    config.inertia_penalty,
                    None if self_motion is None else self_motion[0].index_select(0, rows),
                    None if self_motion is None else self_motion[1].index_select(0, rows),
                    config.self_motion_penalty,
                    batch.h_nom,
                    accel_var,
                    aug_var,
                )
                terms = torch.cat(
                    (
                        terms,
                        context_supervision_term(
                            z, batch.context_target, supervision_weight(config, epoch)
                        ).reshape(1),
                    )
                )
                loss = terms.sum()
                value = float(loss.detach())
                if not math.isfinite(value):
                    raise TrainingDivergedError(
                        f"loss is {value} at epoch {epoch + 1}, batch {b + 1}/{n_batches}; "
                        f"training stopped, {_kept_checkpoint(rd)}. "
                        "Lower lr or check the dataset for outliers."
                    )
                loss.backward()
                opt.step()
                loss_sum, done = loss_sum + value, done + 1
                term_sums = [a + float(b) for a, b in zip(term_sums, terms.detach(), strict=True)]
                term_done += 1
                samples += batch.q.shape[0]
                rate = samples / max(time.perf_counter() - t0, 1e-9)
                if callbacks:
                    callbacks.on_batch(epoch, b, value, rate)
                if stop[0]:
                    next_batch = b + 1
                    if next_batch == n_batches:  # finished the epoch's steps: still validate
                        break
                    rd.save_checkpoint(
                        _state(
                            model,
                            opt,
                            epoch,
                            next_batch,
                            best,
                            (loss_sum, done),
                            config,
                            last_row,
                            (term_sums, term_done),
                        ),
                        epoch,
                        best=False,
                        interrupted=True,
                    )
                    raise KeyboardInterrupt(
                        f"interrupted at epoch {epoch + 1}, batch {next_batch}; checkpoint saved, "
                        "continue with --resume"
                    )
            train_seconds = time.perf_counter() - t0
            rates.append(samples / max(train_seconds, 1e-9))
            val_loss, val_rmse = evaluate(model, val_set, config.val_batch_size, accel_var)
            is_best = val_loss < best[0]
            if is_best:
                best = (val_loss, epoch + 1)
            stats = EpochStats(
                epoch + 1,
                loss_sum / max(done, 1),
                val_loss,
                tuple(float(x) for x in val_rmse),
                rates[-1],
                time.perf_counter() - t0,
                is_best,
                tuple(x / max(term_done, 1) for x in term_sums),
            )
            # The row travels inside the checkpoint: a kill between the two writes below
            # loses no row (the resume appends it, RunDir.reconcile_metrics).
            last_row = _metrics_row(stats, data.joint_names, rd.metrics_header())
            rd.save_checkpoint(
                _state(model, opt, epoch + 1, 0, best, (0.0, 0), config, last_row),
                epoch + 1,
                best=is_best,
            )
            rd.append_metrics(last_row)
            if callbacks:
                callbacks.on_epoch(stats)
            if stop[0]:
                raise KeyboardInterrupt(
                    f"interrupted after epoch {epoch + 1}; checkpoint saved, continue with --resume"
                )
    return _finish(rd, model, data, val_set, config, device, rates, source)


def _draw_lead(config: TrainConfig, epoch: int, batch: int, rows: Tensor) -> Tensor | None:
    """Each window's lead ``d ~ U{0 .. context_lead}`` (B,), or None without a lead. Drawn
    from its own seeded stream (not the noise's), so a run without a lead draws exactly the
    noise it always did, and a resumed run the leads an uninterrupted one would."""
    if config.context_lead == 0:
        return None
    gen = torch.Generator().manual_seed(stream_seed(config.seed, epoch, batch) ^ _LEAD_STREAM)
    lead = torch.randint(0, config.context_lead + 1, (rows.shape[0],), generator=gen)
    return lead.to(rows.device)


#: Distinguishes the lead's stream from the noise's for the same (seed, epoch, batch).
_LEAD_STREAM = 0x5DEECE66D


def _kept_checkpoint(rd: RunDir) -> str:
    """What a stopped run keeps, in words: its last checkpoint, or that it has none."""
    last = rd.checkpoint_dir / "last.pt"
    if last.exists():
        return f"the last checkpoint saved before is kept ({last})"
    return f"no checkpoint had been saved yet, {rd.path} holds no trained weights"


def _accel_noise_variances(
    config: TrainConfig, data_path: str | os.PathLike[str], device: torch.device
) -> tuple[Tensor | None, Tensor | None]:
    """The variances :attr:`TrainConfig.accel_noise_correction` subtracts, each (nq,)
    [rad²/s⁴] or None: the data's acceleration noise (:attr:`TrainConfig.accel_noise_var`, or
    the collection's recorded sensor noise) and the augmentation's ``noise.var_qdd`` (None
    with the augmentation off); both None without the correction."""
    if not config.accel_noise_correction:
        return None, None
    var = (
        np.asarray(config.accel_noise_var, dtype=np.float64)
        if config.accel_noise_var
        else accel_noise_variance(data_path, config.model.nq)
    )
    accel_var = torch.tensor(var, dtype=torch.float32, device=device)
    aug_var = (
        torch.tensor(config.noise.var_qdd, dtype=torch.float32, device=device)
        if config.noise.enabled
        else None
    )
    return accel_var, aug_var


def _nominal_inertia_scale(
    robot: str, world: str, windows: WindowSet, device: torch.device
) -> Tensor:
    """Mean nominal inertia diagonal ``h_i`` [kg·m²] over (up to 256) training configurations
    (with the rotor inertia where the data's world has it: the inertia the arm really has)."""
    import numpy as np

    from cadelac.robot import NominalModel, get_robot

    nominal = NominalModel.for_world(get_robot(robot), world)
    q_all = windows.features[:, : windows.nq].cpu().numpy()
    idx = np.linspace(0, len(q_all) - 1, min(256, len(q_all))).astype(int)
    h = np.mean([np.diag(nominal.mass_matrix(q_all[i].astype(float))) for i in idx], axis=0)
    return torch.as_tensor(h, dtype=torch.float32, device=device)


def _self_motion_table(
    robot: str, world: str, windows: WindowSet, device: torch.device
) -> tuple[Tensor, Tensor]:
    """Per feature row: the self-motion direction n (N, nq) and its nominal inertia h_n (N,)
    (:meth:`~cadelac.robot.NominalModel.self_motion_batch`, one Pinocchio call per row)."""
    from cadelac.robot import NominalModel, get_robot

    nominal = NominalModel.for_world(get_robot(robot), world)
    q_all = windows.features[:, : windows.nq].cpu().double().numpy()
    n, h = nominal.self_motion_batch(q_all)
    h = h.clip(min=1e-6)  # (h_n > 0 for a positive definite H; guards the division)
    return (
        torch.as_tensor(n, dtype=torch.float32, device=device),
        torch.as_tensor(h, dtype=torch.float32, device=device),
    )


def _metrics_row(
    s: EpochStats, joints: tuple[str, ...], header: list[str] | None = None
) -> dict[str, Any]:
    """The ``metrics.csv`` row of an epoch; ``header``: the columns of the run's existing
    file (a run started before the per-term losses keeps its columns when resumed)."""
    row: dict[str, Any] = {
        "epoch": s.epoch,
        "train_loss": s.train_loss,
    }
    row |= {f"train_{k}": v for k, v in zip(TRAIN_TERMS, s.train_terms, strict=False)}
    row["val_loss"] = s.val_loss
    row |= {f"val_rmse_{j}": r for j, r in zip(joints, s.val_rmse, strict=True)}
    row |= {
        "samples_per_s": round(s.samples_per_s, 1),
        "seconds": round(s.seconds, 3),
        "best": int(s.best),
    }
    if header is not None:
        row = {k: v for k, v in row.items() if k in header}
    return row


def _finish(
    rd: RunDir,
    model: ContextualDeLaN,
    data: TrainingData,
    val_set: WindowSet,
    config: TrainConfig,
    device: torch.device,
    rates: list[float],
    source: EncoderSource | None = None,
) -> TrainResult:
    state = rd.load_checkpoint("best", map_location=str(device))
    model.load_state_dict(ContextualDeLaN.from_payload(state[MODEL_KEY]).state_dict())
    _, rmse = evaluate(model, val_set, config.val_batch_size)
    nominal = nominal_rmse(val_set)
    metrics = rd.read_metrics()
    result = TrainResult(
        run_dir=rd.path,
        epochs=int(metrics[-1]["epoch"]) if metrics else 0,
        best_epoch=int(state["best_epoch"]),
        best_val_loss=float(state["best_val_loss"]),
        joint_names=data.joint_names,
        val_rmse_model=tuple(float(x) for x in rmse),
        val_rmse_nominal=tuple(float(x) for x in nominal),
        samples_per_s=float(np.median([float(r["samples_per_s"]) for r in metrics]))
        if metrics
        else 0.0,
        device=str(device),
        extra={"val_envs": list(data.val_envs), "train_envs": list(data.train_envs)},
    )
    if val_set.context_target is not None:  # how well the encoder learned the payload
        result.extra["val_context_rmse"] = context_rmse(model, val_set, config.val_batch_size)
        result.extra["val_context_rmse_mean_guess"] = context_mean_guess_rmse(val_set)
    standardisation = data.context_standardisation
    if standardisation is None and config.encoder_from:  # a taught encoder's, carried over
        standardisation = _source_standardisation(config, source)
    if standardisation is not None:  # what the taught entries stand for
        result.extra[STANDARDISATION_KEY] = standardisation.to_json_dict()
    rd.write_json(RESULTS_FILE, result.to_json())
    plot_loss_curve(metrics, rd.path / LOSS_CURVE_FILE)
    return result


def _source_standardisation(
    config: TrainConfig, source: EncoderSource | None
) -> PayloadStandardisation | None:
    """The payload standardisation of ``encoder_from``'s run (None where it was not taught);
    a resumed run reads it from the source again, and a source gone since is none."""
    if source is not None:
        return source.standardisation
    try:
        return PayloadStandardisation.from_run(Path(config.encoder_from).expanduser())
    except (ConfigError, RunDirError):
        return None


def plot_loss_curve(metrics: list[dict[str, str]], path: Path) -> None:
    """The loss per epoch (log scale) as a PNG: the training loss and, where ``metrics``
    has them, its weighted terms (fit, inertia prior, self-motion prior, context
    supervision; a term that is 0 throughout, one switched off, is left out), and the
    validation loss (the fit on the validation environments, without noise)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [int(r["epoch"]) for r in metrics]
    fig, ax = plt.subplots(figsize=(6, 4))
    # (key, label, line style): a style is a matplotlib linestyle (a name or an on-off dash tuple)
    curves: tuple[tuple[str, str, str | tuple[int, tuple[int, int]]], ...] = (
        ("train_loss", "train total (with noise)", "-"),
        ("train_fit", "train: fit", "--"),
        ("train_inertia_prior", "train: inertia prior (λ-weighted)", ":"),
        ("train_self_motion_prior", "train: self-motion prior (μ-weighted)", "-."),
        ("train_context_supervision", "train: context supervision (κ-weighted)", (0, (1, 3))),
        ("val_loss", "validation envs (fit)", "-"),
    )
    for key, label, style in curves:
        values = [float(r[key]) for r in metrics if r.get(key) not in (None, "")]
        if len(values) != len(epochs) or not any(v > 0 for v in values):
            continue
        ax.plot(
            epochs, values, linestyle=style, label=label, marker="." if len(epochs) < 30 else None
        )
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("normalised loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        with atomic_path(path, hidden=True, error=RunDirError) as tmp:
            fig.savefig(tmp, dpi=100, format="png")
    finally:
        plt.close(fig)
