"""Training windows from an HDF5 dataset: (history, q, qd, qdd, tau_res) per sample.

Sample k of an episode is usable when the n_h samples before it lie in the same episode
(k >= n_h): its history is rows ``k - n_h .. k - 1`` of ``[q, qd, tau_res]``, the controller's
view at step k (Algorithm 2). Windows never cross an episode boundary. Arrays live on the
training device once; a batch is an index gather, so no data loader is needed.

With a *lead* ``d`` the history of target k ends ``d`` samples earlier, rows
``k - d - n_h .. k - d - 1``: the context the MPC holds over its horizon, seen from a later
step (:attr:`~cadelac.training.config.TrainConfig.context_lead`). The lead is clipped so that
the history stays in the target's episode.

The DeLaN's own inputs and its target can be paired differently from the history
(:attr:`~cadelac.training.config.TrainConfig.accel_pairing`): with ``"midpoint"`` the 50 Hz
forward difference ``qdd_k = (qd_{k+1} - qd_k) / dt``, the mean acceleration the held torque
produced over step k, is fitted at the step's mean state ``q̄_k = (q_k + q_{k+1}) / 2``,
``q̇̄_k = (qd_k + qd_{k+1}) / 2`` against ``tau_k - RNEA_nom(q̄_k, q̇̄_k, qdd_k)`` (the held
torque equals the inverse dynamics there to second order in dt, at ``t_k`` to first order);
the history keeps the measured samples, as online.

With ``payload_context`` each row also carries its episode's payload point mass
``(m, m c_x, m c_y, m c_z)`` [kg, kg·m] (CoM in the EE frame), standardised with the training
split's mean and std over its windows (a column the training payloads do not vary is 0 in
both splits): the target of
:attr:`~cadelac.training.config.TrainConfig.context_supervision`. Only a simulated dataset
knows it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from cadelac.errors import DatasetError
from cadelac.io import SCHEMA_VERSION, open_dataset
from cadelac.io.payload_context import PayloadStandardisation
from cadelac.robot import NominalModel, get_robot

FIELDS = ("q", "qd", "qdd", "tau_res")


@dataclass(frozen=True)
class WindowBatch:
    """A batch of training windows (B = batch size, n_h history length, nq joints)."""

    history: Tensor  # (B, n_h, 3 nq): [q, qd, tau_res] before the current step
    q: Tensor  # (B, nq) [rad]
    qd: Tensor  # (B, nq) [rad/s]
    qdd: Tensor  # (B, nq) [rad/s²]
    tau_res: Tensor  # (B, nq) [N·m], the target
    # (B, 4) the standardised payload point mass, where the set carries it (context_supervision)
    context_target: Tensor | None = None
    # (B, nq, nq) [kg·m²] the nominal inertia at the DeLaN's rows, where the set carries it
    # (accel_noise_correction)
    h_nom: Tensor | None = None


class WindowSet:
    """All windows of one split, on one device.

    Args:
        features: (N, 3 nq) rows ``[q, qd, tau_res]``.
        qdd: (N, nq).
        targets: (k,) int64 rows that have a full history in their episode.
        n_history: history length n_h.
        starts: (N,) int64, the first row of each row's episode; default: one episode.
        state: (N, 3 nq) rows ``[q, qd, tau_res]`` the DeLaN is evaluated at and fitted to,
            where they differ from the history's (the ``"midpoint"`` pairing, see the module
            docstring); default ``features``.
        context_target: (N, 4) each row's standardised payload point mass (module
            docstring), or None.
        h_nom: (N, nq, nq) the nominal inertia ``H_nom(q)`` [kg·m²] at each row's DeLaN
            state (:attr:`dynamics_rows`), or None.
    """

    def __init__(
        self,
        features: Tensor,
        qdd: Tensor,
        targets: Tensor,
        n_history: int,
        starts: Tensor | None = None,
        state: Tensor | None = None,
        context_target: Tensor | None = None,
        h_nom: Tensor | None = None,
    ) -> None:
        self.features, self.qdd, self.targets = features, qdd, targets
        self.state = state
        self.context_target = context_target
        self.h_nom = h_nom
        self.n_history = n_history
        self.nq = qdd.shape[1]
        self.starts = (
            torch.zeros(features.shape[0], dtype=torch.int64, device=features.device)
            if starts is None
            else starts
        )

    def __len__(self) -> int:
        return int(self.targets.numel())

    def to(self, device: torch.device) -> WindowSet:
        return WindowSet(
            self.features.to(device),
            self.qdd.to(device),
            self.targets.to(device),
            self.n_history,
            self.starts.to(device),
            None if self.state is None else self.state.to(device),
            None if self.context_target is None else self.context_target.to(device),
            None if self.h_nom is None else self.h_nom.to(device),
        )

    @property
    def dynamics_rows(self) -> Tensor:
        """Rows ``[q, qd, tau_res]`` (N, 3 nq) of the DeLaN's inputs and target."""
        return self.features if self.state is None else self.state

    def subset(self, n: int) -> WindowSet:
        """The first ``n`` windows (deterministic)."""
        return WindowSet(
            self.features,
            self.qdd,
            self.targets[:n],
            self.n_history,
            self.starts,
            self.state,
            self.context_target,
            self.h_nom,
        )

    def max_lead(self, rows: Tensor) -> Tensor:
        """The largest lead each target row allows (B,): its history must start in its
        episode, ``rows - lead - n_h >= starts[rows]``."""
        return rows - self.n_history - self.starts.index_select(0, rows)

    def batch(
        self,
        rows: Tensor,
        measured: Tensor | None = None,
        lead: Tensor | None = None,
        measured_state: Tensor | None = None,
    ) -> WindowBatch:
        """Gather the windows whose *target rows* are ``rows`` (B,).

        Args:
            measured: rows ``[q, qd, tau_res]`` to take the history and the DeLaN's q, qd
                from (a noisy copy of ``features``, :meth:`NoiseAugmenter.noisy_features`);
                default ``features``. The target always comes from the clean rows.
            lead: (B,) samples by which each history ends before its target (see the module
                docstring), clipped to :meth:`max_lead`; default 0.
            measured_state: a noisy copy of :attr:`state` to take the DeLaN's q, qd from,
                where the set has its own state rows; default :attr:`state`.
        """
        nq, n_h = self.nq, self.n_history
        table = self.features if measured is None else measured
        # Row s of this view is table[s : s + n_h] (no copy), so a history is one contiguous
        # block to copy rather than n_h separately indexed rows.
        windows = table.as_strided(
            (table.shape[0] - n_h + 1, n_h, table.shape[1]),
            (table.stride(0), table.stride(0), table.stride(1)),
        )
        first = rows - n_h
        if lead is not None:
            first = first - torch.minimum(lead, self.max_lead(rows))
        history = windows.index_select(0, first)
        if self.state is None:
            now = table.index_select(0, rows)
        else:
            now = (self.state if measured_state is None else measured_state).index_select(0, rows)
        return WindowBatch(
            history,
            now[:, :nq],
            now[:, nq : 2 * nq],
            self.qdd.index_select(0, rows),
            self.dynamics_rows[:, 2 * nq :].index_select(0, rows),
            None if self.context_target is None else self.context_target.index_select(0, rows),
            None if self.h_nom is None else self.h_nom.index_select(0, rows),
        )

    def history_statistics(self) -> tuple[Tensor, Tensor]:
        """Per-feature mean and std over the rows the histories use, each (3 nq,)."""
        return self.features.mean(0), self.features.std(0)

    def target_rms(self) -> Tensor:
        """Per-joint RMS of the target residual torque over the windows (nq,) [N·m]."""
        target = self.dynamics_rows.index_select(0, self.targets)[:, 2 * self.nq :]
        return target.square().mean(0).sqrt()


@dataclass(frozen=True)
class TrainingData:
    """Train and validation windows with the dataset's identity."""

    train: WindowSet
    val: WindowSet
    nq: int
    joint_names: tuple[str, ...]
    train_envs: tuple[int, ...]
    val_envs: tuple[int, ...]
    context_standardisation: PayloadStandardisation | None = None
    """How ``context_target`` was made from the raw ``(m, m c)`` (``payload_context`` only)."""


def _windows(
    path: str | os.PathLike[str],
    split: Literal["train", "val"],
    n_history: int,
    midpoint_nominal: NominalModel | None = None,
    payload_context: bool = False,
) -> WindowSet:
    fields = FIELDS if midpoint_nominal is None else (*FIELDS, "tau")
    with open_dataset(path) as ds:
        ep = ds.load_arrays(fields, split, dtype=np.float32)
        mass, com = ds.episode_payloads(split)
    a = ep.arrays
    features = torch.from_numpy(np.concatenate([a["q"], a["qd"], a["tau_res"]], axis=1))
    parts = [
        np.arange(s + n_history, e, dtype=np.int64)
        for s, e in zip(ep.offsets[:-1], ep.offsets[1:], strict=True)
        if e - s > n_history
    ]
    targets = torch.from_numpy(np.concatenate(parts) if parts else np.empty(0, dtype=np.int64))
    lengths = np.diff(ep.offsets)
    starts = torch.from_numpy(np.repeat(np.asarray(ep.offsets[:-1], dtype=np.int64), lengths))
    state = None if midpoint_nominal is None else _midpoint_rows(a, ep.offsets, midpoint_nominal)
    # raw (m, m c) per row here; load_training_data standardises it with the train split's
    payload = (
        torch.from_numpy(np.repeat(np.c_[mass, mass[:, None] * com], lengths, axis=0))
        if payload_context
        else None
    )
    return WindowSet(
        features, torch.from_numpy(a["qdd"]), targets, n_history, starts, state, payload
    )


def accel_noise_variance(path: str | os.PathLike[str], nq: int) -> np.ndarray:
    """The variance of the noise in a dataset's ``qdd`` per joint (nq,) [rad²/s⁴].

    ``qdd_k = (qd_{k+1} - qd_k) / dt`` of a velocity measured with white noise of standard
    deviation ``σ`` carries ``(e_{k+1} - e_k) / dt``, of variance ``2 σ² / dt²``; ``σ`` is the
    collection's recorded ``sim.qd_noise_std`` (a world's default is resolved into it).

    Raises:
        DatasetError: the dataset records no velocity noise (not a simulated collection).
    """
    with open_dataset(path) as ds:
        attrs = ds.attrs
    sim = attrs.config.get("sim") if isinstance(attrs.config, dict) else None
    sigma = sim.get("qd_noise_std") if isinstance(sim, dict) else None
    if not isinstance(sigma, int | float) or not np.isfinite(sigma) or sigma < 0:
        raise DatasetError(
            f"{path}: records no velocity sensor noise (sim.qd_noise_std); the acceleration "
            "noise correction needs a simulated collection, or set accel_noise_var"
        )
    return np.full(nq, 2.0 * float(sigma) ** 2 / attrs.dt**2)


def step_mean_state(
    q: np.ndarray, qd: np.ndarray, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each step's mean state ``((q_k + q_{k+1}) / 2, (qd_k + qd_{k+1}) / 2)``, (N, nq) each,
    of episodes stacked at ``offsets`` (E + 1,); an episode's last row, whose next sample is
    not recorded, keeps its own."""
    nxt = np.arange(1, q.shape[0] + 1)
    nxt[np.asarray(offsets[1:], dtype=np.int64) - 1] -= 1
    return 0.5 * (q + q[nxt]), 0.5 * (qd + qd[nxt])


def _midpoint_rows(a: dict[str, np.ndarray], offsets: np.ndarray, nominal: NominalModel) -> Tensor:
    """Rows ``[q̄, q̇̄, tau - RNEA_nom(q̄, q̇̄, qdd)]`` at each step's mean state (module
    docstring)."""
    q_mid, qd_mid = step_mean_state(a["q"].astype(np.float64), a["qd"].astype(np.float64), offsets)
    res = a["tau"].astype(np.float64) - nominal.rnea_batch(q_mid, qd_mid, a["qdd"].astype(float))
    return torch.from_numpy(np.concatenate([q_mid, qd_mid, res], axis=1).astype(np.float32))


def load_training_data(
    path: str | os.PathLike[str],
    nq: int,
    n_history: int,
    accel_pairing: str = "sample",
    payload_context: bool = False,
    nominal_inertia: bool = False,
) -> TrainingData:
    """Read the train/val windows of a collected dataset and check it fits the model.

    ``accel_pairing="midpoint"`` fits the DeLaN at each step's mean state (module docstring),
    with the residual against the nominal model of the dataset's robot and world.
    ``payload_context`` gives every row its standardised payload point mass (module
    docstring), both splits with the training split's statistics. ``nominal_inertia`` gives
    every row the nominal model's ``H_nom(q)`` at its DeLaN state (``WindowSet.h_nom``, for
    :attr:`~cadelac.training.config.TrainConfig.accel_noise_correction`).

    Every array is checked for NaN/inf and ``t`` for increasing time stamps within each
    episode first (:meth:`~cadelac.io.reader.Dataset.check_values`, one blockwise pass over
    the file): one bad sample would otherwise turn the normalisation statistics, the
    self-motion table (an SVD of the Jacobian) and every loss into NaN.

    Raises:
        ValueError: an ``accel_pairing`` other than ``"sample"`` or ``"midpoint"``.
        DatasetError: not a dataset, wrong schema version, joint count different from the
            model's, no split, a split without any full window, or a non-finite sample or
            non-increasing ``t`` (naming the array and the episode); with
            ``payload_context``, training episodes that all share one payload.
    """
    if accel_pairing not in ("sample", "midpoint"):
        raise ValueError(f"accel_pairing must be 'sample' or 'midpoint', got {accel_pairing!r}")
    with open_dataset(path) as ds:
        attrs = ds.attrs
        if attrs.schema_version != SCHEMA_VERSION:
            raise DatasetError(
                f"{path}: schema version {attrs.schema_version}, training reads version "
                f"{SCHEMA_VERSION}; re-collect it with this cadelac"
            )
        if attrs.kind != "dataset":
            raise DatasetError(f"{path}: is a '{attrs.kind}', train on a collected dataset")
        if attrs.nq != nq:
            raise DatasetError(
                f"{path}: holds {attrs.nq} joints ({', '.join(attrs.joint_names)}), the model "
                f"has nq = {nq}; set model.nq or use a dataset of the same arm"
            )
        if not ds.has_split:
            raise DatasetError(f"{path}: has no train/val split of environments")
        ds.check_values()
        train_envs = tuple(int(e) for e in ds.train_envs)
        val_envs = tuple(int(e) for e in ds.val_envs)
    if not val_envs:
        raise DatasetError(f"{path}: no validation environments; collect with a val fraction > 0")
    nominal = (
        NominalModel.for_world(get_robot(attrs.robot), attrs.world)
        if accel_pairing == "midpoint" or nominal_inertia
        else None
    )
    midpoint = nominal if accel_pairing == "midpoint" else None
    train = _windows(path, "train", n_history, midpoint, payload_context)
    val = _windows(path, "val", n_history, midpoint, payload_context)
    if nominal_inertia:
        assert nominal is not None
        for ws in (train, val):
            q = ws.dynamics_rows[:, :nq].double().numpy()
            ws.h_nom = torch.from_numpy(nominal.mass_matrix_batch(q).astype(np.float32))
    for name, ws in (("train", train), ("val", val)):
        if len(ws) == 0:
            raise DatasetError(
                f"{path}: the {name} split has no episode longer than n_h = {n_history}"
            )
    if train.context_target is not None and val.context_target is not None:
        raw = train.context_target.double()
        # over the rows the loss sees (those with a full history), so an episode weighs by its
        # number of windows, as in the loss
        seen = raw.index_select(0, train.targets)
        # exact comparison, not std > 0: a constant column's std may round to ~1e-17
        varies = seen.amax(0) > seen.amin(0)
        if not bool(varies.any()):
            raise DatasetError(
                f"{path}: every training episode has the same payload; context_supervision "
                "needs environments that differ in payload (a simulated collection)"
            )
        # A column the training payloads do not vary (every payload on the tool axis, say)
        # cannot be learned from them: it is 0 in both splits, rather than a validation value
        # divided by ~0
        mean = seen.mean(0)
        std = torch.where(varies, seen.std(0), torch.ones_like(mean))
        train.context_target = ((raw - mean) / std * varies).float()
        val.context_target = ((val.context_target.double() - mean) / std * varies).float()
        standardisation = PayloadStandardisation(
            tuple(mean.tolist()), tuple((varies / std).tolist())
        )
    else:
        standardisation = None
    return TrainingData(
        train, val, nq, tuple(attrs.joint_names), train_envs, val_envs, standardisation
    )
