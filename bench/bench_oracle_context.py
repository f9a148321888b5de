"""Is the missing inertia the encoder's fault or the residual network's? An oracle context.

Usage::

    .venv/bin/python bench/bench_oracle_context.py --data DATA.h5 --probe PROBE.h5 \\
        [--run RUN] [--epochs 120] [--lr 3e-3] [--hidden 30 20] [--json OUT.json]

Issue 13 asks the learned residual to keep >= 70 % of the payload's inertia
(``bench/bench_inertia.py``), and ``bench/bench_identifiability.py`` shows that with a torque
dither in the data the inertia is identifiable even from the encoder's 15-sample window. What
the jointly trained model keeps is the product of two learned maps: the encoder's
``z = E(history)`` must recover the payload, and the residual DeLaN's ``H~(q, z)`` must turn it
into the 7 × 7 inertia of a point mass seen through the arm's kinematics. This trains the
residual DeLaN alone, with the encoder replaced by the truth,

    z = ((m, m c_x, m c_y, m c_z) - mean) / std      (the payload point mass, EE frame)

with everything else as ``cadelac train`` does it: the paper's loss (no prior), the same noise
augmentation (``var_qd`` on the DeLaN's qd, ``var_qdd`` on its qdd, ``var_tau`` on the target),
Adam at ``--lr`` with batch ``--batch``, the best epoch by the validation loss. It then reports
the share ``H~_ii / ΔH_ii`` per joint on ``--probe``'s validation states (payload >= 1 kg) as
``bench_inertia.py`` measures it; with ``--run`` the jointly trained run's share on the same
states is printed beside it. An oracle share near the run's says the residual network (its
size, the data, the fit) is the limit; an oracle share far above it says the encoder is.

``--supervised`` goes one step further: it fits ``H~(q, z)`` to the exact ``ΔH(q)`` of each
training row (Pinocchio's CRBA, loaded minus nominal), ``mean ||H~ - ΔH||_F² / mean ||ΔH||_F²``,
with no torque in the loss. What that keeps is what the network can represent of a point mass
on unseen payloads; the gap from there to the torque-trained oracle is what fitting it through
measured torques costs.

``--accel true`` trains on the simulator's acceleration at the sample time (``qdd_true``) and the
residual ``tau - RNEA_nom(q, qd, qdd_true)`` instead of the 50 Hz forward difference of the
measured velocity: with clean sensors that is the exact inverse dynamics at ``t_k``, so what it
keeps above ``--accel measured`` is what the finite-difference acceleration (its noise, and the
zero-order hold's mean over 20 ms) costs. No robot measures ``qdd_true``; it is a diagnosis.
``--accel midpoint`` keeps the finite difference but pairs it with the step's mean state, which a
robot does have (see :func:`accel_rows`).

``--accel-noise-correction`` keeps the residual-torque loss and subtracts the acceleration
noise's expected share of it (:func:`cadelac.training.objective.accel_noise_correction`, what
``cadelac train --set accel_noise_correction=true`` does): the data's ``2 σ_qd² / dt²`` from the
collection's recorded sensor noise, and the augmentation's ``var_qdd`` unless ``--no-noise``.

``--z-noise`` trains with the context off the truth by Gaussian offsets of the given standard
deviations (standardised units, one draw per episode and epoch), the size of a jointly trained
encoder's error (its ``val_context_rmse``); the probe is measured with the exact payload. It tells
whether an imperfect context at training time, an errors-in-variables regression on ``z``, is
what flattens ``H~``'s dependence on the payload.

``--z-from RUN`` trains on a jointly trained run's own context instead of the truth: the run's
encoder, frozen, gives ``z`` on every training and validation window (from the clean history),
and a fresh residual DeLaN with the run's context size is fitted on it (a two-stage schedule's
second stage). The share is then measured through that encoder on the probe's histories, and
with the taught entries given the true payload where the run was taught it
(``context_supervision``). A share near the jointly trained run's says the encoder's actual
estimate (its error correlated with the state and the residual, which ``--z-noise``'s
independent offsets are not) is where the inertia is lost; a share near the oracle's says the
joint optimisation is. ``--z-entries K`` keeps only the first ``K`` entries of that context (the
others zero, in training and in the measurement): with ``K = 4`` of a taught run, the DeLaN sees
the encoder's payload estimate and not its free entries. ``--z-episode-mean`` trains on each
episode's mean of that context instead of each window's (not causal, a diagnosis: it removes the
context's variation along the motion and keeps its error per episode, as ``--z-noise`` has it).

``--forward`` fits the forward dynamics instead of the residual torque:
``qdd^ = (H_nom + H~)^{-1} (tau - (C qd + g)_nom - c~ - g~ - d~)`` against the measured
``qdd``, each joint scaled by its standard deviation (:func:`forward_rows`). The commanded
torque is exact, so the acceleration's noise is in the target only, where the residual-torque
loss has it in the input and the target (``bench/bench_accel_bias.py``). It needs
``--no-noise``. Measured on 1000 payloads it is not the remedy (README, "The acceleration's
noise"): it overestimates the inertia 2-10 times.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time

import numpy as np
import torch
from rich.console import Console
from rich.table import Table
from torch import Tensor

from cadelac.dynamics.model import ContextualDeLaN, ModelConfig
from cadelac.dynamics.runtime import MODEL_KEY
from cadelac.errors import ConfigError
from cadelac.evaluate.inertia import (
    inertia_stats,
    measure_inertia,
    payload_delta_h,
    sample_val_states,
)
from cadelac.io import open_dataset
from cadelac.io.payload_context import PayloadStandardisation
from cadelac.io.rundir import RunDir
from cadelac.robot import NominalModel, get_robot
from cadelac.training.config import NoiseConfig
from cadelac.training.data import (
    WindowBatch,
    WindowSet,
    accel_noise_variance,
    load_training_data,
    step_mean_state,
)
from cadelac.training.loop import episode_contexts
from cadelac.training.noise import NoiseAugmenter
from cadelac.training.objective import objective_terms


def payload_rows(path: str, split: str) -> np.ndarray:
    """Per sample of ``split`` (in ``load_arrays`` order) the payload ``(m, m c)`` (N, 4)."""
    with open_dataset(path) as ds:
        rows = []
        for ep in ds.episodes(split):  # type: ignore[arg-type]
            c = np.asarray(ep.payload_com, dtype=np.float64)
            rows.append(np.tile(np.r_[ep.payload_mass, ep.payload_mass * c], (ep.num_samples, 1)))
    return np.concatenate(rows)


def accel_rows(
    path: str, split: str, nominal: NominalModel, mode: str
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(q, qd, qdd, tau - RNEA_nom(q, qd, qdd))`` of ``split`` in ``load_arrays`` order.

    ``mode="true"``: the measured state with the simulator's ``qdd_true``. ``"midpoint"``: the
    forward difference ``qdd_k = (qd_{k+1} - qd_k) / dt`` (the mean acceleration the held
    torque produced over the step) with the step's mean state ``((q_k + q_{k+1}) / 2,
    (qd_k + qd_{k+1}) / 2)``, which the mean torque equals to second order in ``dt`` where the
    state at ``t_k`` is first order; an episode's last row keeps its own state.
    """
    fields = ("q", "qd", "qdd_true" if mode == "true" else "qdd", "tau")
    with open_dataset(path) as ds:
        ep = ds.load_arrays(fields, split, dtype=np.float64)
    q, qd, qdd, tau = (ep.arrays[f] for f in fields)
    if mode == "midpoint":  # as cadelac train --set accel_pairing=midpoint
        q, qd = step_mean_state(q, qd, ep.offsets)
    res = tau - nominal.rnea_batch(q, qd, qdd)
    return tuple(torch.from_numpy(x).float() for x in (q, qd, qdd, res))  # type: ignore[return-value]


def oracle_z(descriptor: np.ndarray, mean: np.ndarray, std: np.ndarray) -> Tensor:
    return torch.from_numpy(((descriptor - mean) / std).astype(np.float32))


def encoder_z(
    model: ContextualDeLaN,
    ws: WindowSet,
    entries: int | None = None,
    batch: int = 8192,
    episodes: bool = False,
) -> Tensor:
    """The frozen encoder's context (N, nz) at every row of ``ws``, from the clean history
    ending before it (with ``episodes``, its episode's mean of that, as ``cadelac train --set
    frozen_context=episode`` fits on), with the entries from ``entries`` on zero (all kept by
    default); rows without a full history (never a target) stay zero."""
    if episodes:
        z = episode_contexts(model, ws, batch)
    else:
        z = torch.zeros(ws.features.shape[0], model.config.nz)
        with torch.no_grad():
            for a in range(0, len(ws), batch):
                rows = ws.targets[a : a + batch]
                z[rows] = model.encode(ws.batch(rows).history)
    if entries is not None:
        z[:, entries:] = 0.0
    return z


class _FirstEntries:
    """A trained model whose context keeps its first ``entries`` entries, the others zero
    (all kept for None), for :func:`~cadelac.evaluate.inertia.measure_inertia`."""

    def __init__(self, model: ContextualDeLaN, entries: int | None) -> None:
        self.model, self.entries = model, entries
        self.config, self.delan = model.config, model.delan

    def encode(self, history: Tensor) -> Tensor:
        z = self.model.encode(history)
        if self.entries is not None:
            z = torch.cat([z[:, : self.entries], torch.zeros_like(z[:, self.entries :])], 1)
        return z


def rows_delta_h(nominal: NominalModel, q: np.ndarray, descriptor: np.ndarray) -> Tensor:
    """The payload's exact ``ΔH(q)`` (N, nq, nq) [kg·m²] at every row, from its ``(m, m c)``."""
    mass = descriptor[:, 0]
    com = np.divide(
        descriptor[:, 1:],
        mass[:, None],
        out=np.zeros_like(descriptor[:, 1:]),
        where=mass[:, None] > 0,
    )
    return torch.from_numpy(payload_delta_h(nominal, q, mass, com)).float()


def forward_rows(nominal: NominalModel, ws: WindowSet) -> tuple[Tensor, Tensor]:
    """Per row of ``ws``'s DeLaN rows ``[q, qd, tau_res]``: the nominal mass matrix ``H(q)``
    (N, nq, nq) [kg·m²] and the torque left for acceleration, ``tau - (C qd + g)(q, qd)``
    (N, nq) [N·m], with ``tau = tau_res + RNEA_nom(q, qd, qdd)`` the commanded torque."""
    nq = ws.nq
    rows = ws.dynamics_rows.double().numpy()
    q, qd, res = rows[:, :nq], rows[:, nq : 2 * nq], rows[:, 2 * nq :]
    qdd = ws.qdd.double().numpy()
    tau = res + nominal.rnea_batch(q, qd, qdd)
    net = tau - nominal.rnea_batch(q, qd, np.zeros_like(qdd))
    H = nominal.mass_matrix_batch(q).astype(np.float32)
    return torch.from_numpy(H), torch.from_numpy(net.astype(np.float32))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", required=True, help="training dataset")
    ap.add_argument("--probe", required=True, help="dataset whose validation states are measured")
    ap.add_argument("--run", help="a jointly trained run to compare on the same states")
    ap.add_argument("--epochs", type=int, default=120)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--hidden", type=int, nargs="+", default=[30, 20])
    ap.add_argument("--eps", type=float, default=0.1)
    ap.add_argument(
        "--friction", action="store_true", help="with the learned friction term (model.friction)"
    )
    ap.add_argument(
        "--supervised",
        action="store_true",
        help="fit H~ to the exact ΔH (||H~ - ΔH||_F²) instead of the residual torque: what the "
        "network can represent, without the torques' noise",
    )
    ap.add_argument(
        "--accel",
        choices=("measured", "midpoint", "true"),
        default="measured",
        help="the acceleration to fit with: the dataset's finite difference at the sample's "
        "state (measured), the same at the step's mean state (midpoint), or the simulator's "
        "at the sample time (true, with its exact residual torque; a diagnosis)",
    )
    ap.add_argument("--no-noise", action="store_true", help="train without noise augmentation")
    ap.add_argument(
        "--forward",
        action="store_true",
        help="fit the forward dynamics, the measured qdd from the exact commanded torque, "
        "instead of the residual torque (needs --no-noise; see the module docstring)",
    )
    ap.add_argument(
        "--accel-noise-correction",
        action="store_true",
        help="subtract the acceleration noise's expected share of the fit "
        "(cadelac.training.objective.accel_noise_correction; the data's variance from its "
        "recorded sensor noise, and the augmentation's where it is on)",
    )
    ap.add_argument(
        "--z-noise",
        type=float,
        nargs=4,
        metavar=("M", "MCX", "MCY", "MCZ"),
        help="train with the context off by this many standard deviations (per entry, one "
        "Gaussian draw per episode and epoch), as a jointly trained encoder's estimate is; the "
        "measurement keeps the exact payload",
    )
    ap.add_argument(
        "--z-from",
        metavar="RUN",
        help="train on this jointly trained run's frozen encoder's context instead of the truth "
        "(the DeLaN gets the run's context size); measured through the same encoder",
    )
    ap.add_argument(
        "--z-entries",
        type=int,
        metavar="K",
        help="with --z-from: keep the first K context entries, the others zero (training and "
        "measurement)",
    )
    ap.add_argument(
        "--z-episode-mean",
        action="store_true",
        help="with --z-from: train on each episode's mean context, not each window's "
        "(a diagnosis; the measurement stays per window)",
    )
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=200, help="probe states per environment")
    ap.add_argument("--json")
    args = ap.parse_args()
    if args.epochs < 1 or args.batch < 1 or not (math.isfinite(args.lr) and args.lr > 0):
        ap.error("--epochs and --batch must be >= 1 and --lr a positive number")
    if args.accel_noise_correction and (args.forward or args.supervised or args.accel == "true"):
        ap.error("--accel-noise-correction corrects the residual-torque fit of a measured qdd")
    if args.z_noise is not None and not all(math.isfinite(x) and x >= 0 for x in args.z_noise):
        ap.error("--z-noise takes four finite standard deviations >= 0")
    z_noise = None if args.z_noise is None else torch.tensor(args.z_noise)
    if args.z_from is not None and (args.z_noise is not None or args.supervised):
        ap.error("--z-from trains on the run's context: not with --z-noise or --supervised")
    if args.z_episode_mean and args.z_from is None:
        ap.error("--z-episode-mean averages --z-from's context; give --z-from")
    if args.z_entries is not None and (args.z_from is None or args.z_entries < 1):
        ap.error("--z-entries K needs --z-from and K >= 1")
    if args.z_from is not None and args.run is not None and args.run != args.z_from:
        ap.error("--z-from compares with its own run; leave --run out")
    if args.forward and (args.supervised or not args.no_noise):
        ap.error(
            "--forward needs --no-noise (its rows hold the measured state) and not --supervised"
        )
    torch.set_num_threads(args.threads)
    console = Console(width=120)

    with open_dataset(args.data) as ds:
        robot, world = ds.attrs.robot, ds.attrs.world
    spec = get_robot(robot)
    source = None  # the run whose frozen encoder gives the context (--z-from)
    if args.z_from is not None:
        args.run = args.z_from
        state = RunDir.open(args.z_from).load_checkpoint("best")  # weights_only=True inside
        source = ContextualDeLaN.from_payload(state[MODEL_KEY]).eval()
        if args.z_entries is not None and args.z_entries > source.config.nz:
            ap.error(f"--z-entries {args.z_entries}: {args.z_from} has {source.config.nz}")
    mc = ModelConfig(
        nq=spec.nq,
        nz=4 if source is None else source.config.nz,
        hidden=tuple(args.hidden),
        eps=args.eps,
        friction="viscous_coulomb" if args.friction else "none",
    )
    data = load_training_data(args.data, mc.nq, mc.n_history)
    nominal = NominalModel.for_world(spec, world)
    if source is not None:  # before --accel swaps the rows: the run's encoder read these
        t_enc = time.perf_counter()
        z_train, z_val = (
            encoder_z(source, ws, args.z_entries, episodes=args.z_episode_mean)
            for ws in (data.train, data.val)
        )
        console.print(
            f"context from {args.z_from}'s encoder on {len(data.train) + len(data.val)} windows "
            f"({time.perf_counter() - t_enc:.0f} s)"
        )
    if args.accel != "measured":  # swap in the rows and their residual before any statistics
        for ws, split in ((data.train, "train"), (data.val, "val")):
            q, qd, ws.qdd, res = accel_rows(args.data, split, nominal, args.accel)
            ws.features[:] = torch.cat([q, qd, res], 1)
    desc_train, desc_val = payload_rows(args.data, "train"), payload_rows(args.data, "val")
    mean, std = desc_train.mean(0), desc_train.std(0) + 1e-9
    if source is None:
        z_train, z_val = oracle_z(desc_train, mean, std), oracle_z(desc_val, mean, std)

    torch.manual_seed(args.seed)
    model = ContextualDeLaN(mc)  # its encoder only holds the normalisation; z is the oracle
    hmean, hstd = data.train.history_statistics()
    model.fit_normalization(hmean, hstd, data.train.target_rms())
    delan, scale = model.delan, model.tau_res_scale
    augment = NoiseAugmenter(
        NoiseConfig(enabled=not args.no_noise), torch.device("cpu"), torch.float32
    )
    opt = torch.optim.Adam(delan.parameters(), lr=args.lr)
    train, val = data.train, data.val

    dH_train = dH_val = None
    if args.supervised:  # the exact ΔH at every row: H~ is fitted to it, not to torques
        dH_train, dH_val = (
            rows_delta_h(nominal, ws.features[:, : mc.nq].double().numpy(), desc)
            for ws, desc in ((data.train, desc_train), (data.val, desc_val))
        )
        dH_scale = float(dH_train[data.train.targets].square().sum((1, 2)).mean())

    fwd_train = fwd_val = None
    qdd_scale = torch.ones(mc.nq)
    if args.forward:  # per row H_nom(q), tau - (C qd + g)_nom, and each joint's qdd scale
        fwd_train, fwd_val = (forward_rows(nominal, ws) for ws in (train, val))
        qdd_scale = train.qdd.index_select(0, train.targets).std(0)

    h_nom_train = h_nom_val = accel_var = aug_var = None
    if args.accel_noise_correction:  # H_nom at every DeLaN row, and the noise's variances
        h_nom_train, h_nom_val = (
            torch.from_numpy(
                nominal.mass_matrix_batch(ws.dynamics_rows[:, : mc.nq].double().numpy())
            ).float()
            for ws in (train, val)
        )
        accel_var = torch.from_numpy(accel_noise_variance(args.data, mc.nq)).float()
        if not args.no_noise:
            aug_var = torch.tensor(NoiseConfig().var_qdd)
        console.print(f"acceleration noise variance {accel_var.tolist()} rad²/s⁴")

    def loss_of(
        b: WindowBatch,
        rows: Tensor,
        z: Tensor,
        dH: Tensor | None,
        fwd: tuple[Tensor, Tensor] | None,
        h_nom_rows: Tensor | None,
        aug: Tensor | None,
    ) -> Tensor:
        if fwd is not None:  # the measured qdd from the exact torque: noise in the target only
            H_nom, tau_net = (x.index_select(0, rows) for x in fwd)
            qdd = delan.forward_dynamics(b.q, b.qd, tau_net, z, H_nom, torch.zeros_like(tau_net))
            return ((qdd - b.qdd) / qdd_scale).square().mean()
        if dH is None:  # the paper's loss (no prior): the residual torque
            h_nom = None if h_nom_rows is None else h_nom_rows.index_select(0, rows)
            terms = objective_terms(
                delan,
                b.q,
                b.qd,
                b.qdd,
                z,
                b.tau_res,
                scale,
                None,
                0.0,
                None,
                None,
                0.0,
                h_nom,
                accel_var,
                aug if h_nom is not None else None,
            )
            return terms[0]
        err = delan.mass_matrix(b.q, z) - dH[rows]
        return err.square().sum((1, 2)).mean() / dH_scale

    def fit_of(
        ws: WindowSet,
        z: Tensor,
        dH: Tensor | None,
        targets: Tensor,
        fwd: tuple[Tensor, Tensor] | None,
        h_nom_rows: Tensor | None,
    ) -> float:
        """The loss over ``targets`` rows of ``ws``, without noise (the selection's measure)."""
        with torch.no_grad():
            total, n = 0.0, 0
            for a in range(0, targets.numel(), 8192):
                rows = targets[a : a + 8192]
                loss = loss_of(ws.batch(rows), rows, z[rows], dH, fwd, h_nom_rows, None)
                total, n = total + float(loss) * rows.numel(), n + rows.numel()
        return total / n

    def val_loss() -> float:
        return fit_of(val, z_val, dH_val, val.targets, fwd_val, h_nom_val)

    # ~8k fixed training windows: the training fit beside the validation one tells
    # underfitting (both high) from a failure to generalise to unseen payloads (val only)
    train_probe = train.targets[:: max(1, len(train) // 8192)]

    # each row's episode index (rows share their episode's start), for --z-noise's offsets
    episode = torch.unique(train.starts, return_inverse=True)[1] if z_noise is not None else None
    best, best_epoch, best_state = math.inf, 0, copy.deepcopy(delan.state_dict())
    gen = torch.Generator().manual_seed(args.seed)
    t0 = time.perf_counter()
    for epoch in range(args.epochs):
        perm = train.targets[torch.randperm(len(train), generator=gen)]
        measured = augment.noisy_features(train.features, gen)
        z_epoch = z_train
        if z_noise is not None and episode is not None:  # one offset per episode
            offsets = torch.randn(int(episode.max()) + 1, 4, generator=gen) * z_noise
            z_epoch = z_train + offsets[episode]
        for a in range(0, perm.numel(), args.batch):
            rows = perm[a : a + args.batch]
            b = augment(train.batch(rows, measured), gen)
            opt.zero_grad(set_to_none=True)
            loss_of(b, rows, z_epoch[rows], dH_train, fwd_train, h_nom_train, aug_var).backward()
            opt.step()
        loss = val_loss()
        if loss < best:
            best, best_epoch, best_state = loss, epoch + 1, copy.deepcopy(delan.state_dict())
        if (epoch + 1) % 10 == 0 or epoch == 0:
            console.print(
                f"epoch {epoch + 1}: train fit "
                f"{fit_of(train, z_train, dH_train, train_probe, fwd_train, h_nom_train):.4f}"
                f", val fit {loss:.4f} (best {best:.4f} at {best_epoch})"
            )
    delan.load_state_dict(best_state)
    train_fit = fit_of(train, z_train, dH_train, train_probe, fwd_train, h_nom_train)
    minutes = (time.perf_counter() - t0) / 60

    taught = None  # --z-from: the share with the taught entries given the true payload
    if source is None:
        states = sample_val_states(args.probe, mc.n_history, samples=args.samples)
        dH = payload_delta_h(nominal, states.q, states.payload_mass, states.payload_com)
        desc = np.c_[states.payload_mass, states.payload_mass[:, None] * states.payload_com]
        with torch.no_grad():
            H = delan.mass_matrix(torch.from_numpy(states.q).float(), oracle_z(desc, mean, std))
        oracle = inertia_stats(H.double().numpy(), dH)
    else:  # the run's encoder with this DeLaN, measured as bench_inertia.py does
        combined = copy.deepcopy(source)
        combined.delan.load_state_dict(delan.state_dict())
        combined = _FirstEntries(combined.to(torch.float64), args.z_entries)
        oracle = measure_inertia(combined, args.probe, samples=args.samples).overall
        try:  # a run taught the payload (context_supervision) records its standardisation
            standard = PayloadStandardisation.from_run(args.z_from)
        except ConfigError:
            standard = None
        if standard is not None:
            taught = measure_inertia(
                combined, args.probe, samples=args.samples, payload_context=standard
            ).overall
    joint = None
    if args.run:
        if source is not None:  # --z-from's run, loaded above
            run_model = copy.deepcopy(source).to(torch.float64)
        else:
            state = RunDir.open(args.run).load_checkpoint("best")  # weights_only=True inside
            run_model = ContextualDeLaN.from_payload(state[MODEL_KEY]).to(torch.float64).eval()
        joint = measure_inertia(run_model, args.probe, samples=args.samples).overall

    table = Table(title=f"share H~_ii / ΔH_ii (median over {oracle.n_states} probe states)")
    table.add_column("")
    for i in range(spec.nq):
        table.add_column(f"j{i + 1}", justify="right")
    table.add_column("frob err", justify="right")
    table.add_row(
        f"{'oracle z' if source is None else 'run encoder z'} (epoch {best_epoch})",
        *(f"{x:.2f}" for x in oracle.share_median),
        f"{oracle.frob_err_median:.2f}",
    )
    if taught is not None:
        table.add_row(
            "  same, true payload in z",
            *(f"{x:.2f}" for x in taught.share_median),
            f"{taught.frob_err_median:.2f}",
        )
    if joint is not None:
        table.add_row(
            "encoder (--run)",
            *(f"{x:.2f}" for x in joint.share_median),
            f"{joint.frob_err_median:.2f}",
        )
    loss_name = (
        "||H~ - ΔH||² (supervised)"
        if args.supervised
        else "forward dynamics (qdd)"
        if args.forward
        else "residual torque"
    )
    console.print(
        f"data {args.data} ({len(train)} training windows, world {world}); residual DeLaN "
        f"hidden {tuple(args.hidden)}, eps {args.eps}, friction term {mc.friction}, "
        f"{args.epochs} epochs at lr {args.lr} (fit at the best epoch: train {train_fit:.4f}, "
        f"val {best:.4f}), "
        f"noise {'off' if args.no_noise else 'on'}, acceleration {args.accel}, loss "
        f"{loss_name}; "
        f"{minutes:.1f} min"
    )
    console.print(table)
    if args.json:
        out = {
            "data": args.data,
            "probe": args.probe,
            "epochs": args.epochs,
            "lr": args.lr,
            "hidden": args.hidden,
            "friction": mc.friction,
            "supervised": args.supervised,
            "accel": args.accel,
            "forward": args.forward,
            "accel_noise_correction": args.accel_noise_correction,
            "z_noise": args.z_noise,
            "z_from": args.z_from,
            "z_entries": args.z_entries,
            "z_episode_mean": args.z_episode_mean,
            "taught": None if taught is None else taught.to_json_dict(),
            "best_epoch": best_epoch,
            "best_val_fit": best,
            "train_fit": train_fit,
            "oracle": oracle.to_json_dict(),
            "run": args.run,
            "joint": None if joint is None else joint.to_json_dict(),
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
        console.print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
