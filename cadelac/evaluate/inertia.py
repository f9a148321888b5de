"""How much of a payload's inertia the learned residual carries.

At a validation state k (joint position ``q_k`` [rad]) of an episode whose end effector
carries a point mass ``m`` [kg] at ``c`` [m] (end-effector frame), the payload's exact
contribution to the joint-space inertia is

    ΔH(q_k) = H_loaded(q_k) - H_nominal(q_k) = m J_c(q_k)ᵀ J_c(q_k)        [kg·m²]

(``J_c`` the 3 × nq linear Jacobian of the payload point; the rotor inertia is in both
terms and cancels). The learned residual inertia is ``H~(q_k, z_k) = L Lᵀ`` of the DeLaN with
``z_k = E(history_k)`` from the encoder on the real window the training uses: rows
``k - n_h .. k - 1`` of ``[q, qd, tau_res]`` of the same episode (so ``k >= n_h``).

Per joint i and state k:

    share_i(k)   = H~_ii(q_k, z_k) / ΔH_ii(q_k)                       [-]
    row_err_i(k) = ||(H~ - ΔH)_i,:||_2 / ||ΔH_i,:||_2                  [-]
    frob_err(k)  = ||H~ - ΔH||_F / ||ΔH||_F                            [-]

and the statistics are medians and quartiles over states. Where ``ΔH_ii`` is tiny (the
payload point near joint i's axis) ``share_i`` is a ratio of two small numbers; it is also
reported over the states with ``ΔH_ii > tiny`` only, with their count.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from cadelac.errors import DatasetError
from cadelac.io import open_dataset, validate_dataset
from cadelac.io.payload_context import PayloadStandardisation, point_mass
from cadelac.robot import NominalModel, Payload, get_robot

TINY_DELTA_H = 1e-3
"""Default threshold on ``ΔH_ii`` [kg·m²] for the share over non-tiny states."""


class _MassMatrix(Protocol):
    def mass_matrix(self, q: Tensor, z: Tensor) -> Tensor: ...


class _HasHistory(Protocol):
    @property
    def n_history(self) -> int: ...


class InertiaModel(Protocol):
    """What is read of a model: ``config.n_history``, ``encode`` and ``delan.mass_matrix``
    (a :class:`~cadelac.dynamics.model.ContextualDeLaN` is one)."""

    @property
    def config(self) -> _HasHistory: ...

    @property
    def delan(self) -> _MassMatrix: ...

    def encode(self, history: Tensor) -> Tensor: ...


@dataclass(frozen=True)
class InertiaStates:
    """Selected validation states (K of them) and their histories.

    Attributes:
        history: (K, n_h, 3 nq) float32 rows ``[q, qd, tau_res]`` before each state, as stored
            ([rad], [rad/s], [N·m]).
        q: (K, nq) joint positions at the states [rad].
        env_id: (K,) environment of each state.
        episode: (K,) episode names.
        row: (K,) sample index k of each state within its episode.
        payload_mass: (K,) [kg].
        payload_com: (K, 3) [m], end-effector frame.
    """

    history: np.ndarray
    q: np.ndarray
    env_id: np.ndarray
    episode: tuple[str, ...]
    row: np.ndarray
    payload_mass: np.ndarray
    payload_com: np.ndarray

    def __len__(self) -> int:
        return int(self.q.shape[0])


def sample_val_states(
    path: str | os.PathLike[str],
    n_history: int,
    *,
    min_mass: float = 1.0,
    samples: int = 200,
    seed: int = 0,
) -> InertiaStates:
    """Pick up to ``samples`` states per validation environment with payload mass >=
    ``min_mass`` [kg], spread evenly over the environment's episodes (random rows with a
    full history within each, ``seed``-determined).

    Raises:
        DatasetError: no split, or no validation environment qualifies.
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    rng = np.random.default_rng(seed)
    by_env: dict[int, list[Any]] = {}
    with open_dataset(path) as ds:
        for ep in ds.episodes("val", dtype=np.float32):
            if ep.payload_mass >= min_mass and ep.num_samples > n_history:
                by_env.setdefault(ep.env_id, []).append(ep)
    if not by_env:
        raise DatasetError(
            f"{path}: no validation episode with payload mass >= {min_mass} kg and more than "
            f"n_h = {n_history} samples"
        )
    hist, qs, envs, names, rows, masses, coms = [], [], [], [], [], [], []
    for env in sorted(by_env):
        eps = by_env[env]
        quota = [len(c) for c in np.array_split(np.arange(samples), len(eps))]
        for ep, n in zip(eps, quota, strict=True):
            valid = np.arange(n_history, ep.num_samples)
            if n == 0:
                continue
            ks = np.sort(rng.choice(valid, size=min(n, valid.size), replace=False))
            feats = np.concatenate([ep.q, ep.qd, ep.tau_res], axis=1)
            hist.append(np.stack([feats[k - n_history : k] for k in ks]))
            qs.append(ep.q[ks])
            envs += [ep.env_id] * ks.size
            names += [ep.name] * ks.size
            rows.append(ks)
            masses += [ep.payload_mass] * ks.size
            coms += [np.asarray(ep.payload_com, dtype=np.float64)] * ks.size
    return InertiaStates(
        history=np.concatenate(hist).astype(np.float32, copy=False),
        q=np.concatenate(qs).astype(np.float64),
        env_id=np.asarray(envs, dtype=np.int64),
        episode=tuple(names),
        row=np.concatenate(rows).astype(np.int64),
        payload_mass=np.asarray(masses, dtype=np.float64),
        payload_com=np.stack(coms),
    )


def payload_delta_h(
    nominal: NominalModel, q: np.ndarray, payload_mass: np.ndarray, payload_com: np.ndarray
) -> np.ndarray:
    """``ΔH(q_k) = H_loaded(q_k) - H_nominal(q_k)`` (K, nq, nq) [kg·m²] from Pinocchio's CRBA,
    the loaded model being ``nominal.with_payload(Payload(m_k, c_k))``."""
    loaded: dict[tuple[float, ...], NominalModel] = {}
    out = np.empty((q.shape[0], nominal.nq, nominal.nq))
    for k in range(q.shape[0]):
        key = (float(payload_mass[k]), *(float(c) for c in payload_com[k]))
        model = loaded.get(key)
        if model is None:
            model = nominal.with_payload(Payload(key[0], (key[1], key[2], key[3])))
            loaded[key] = model
        out[k] = model.mass_matrix(q[k]) - nominal.mass_matrix(q[k])
    return out


@torch.no_grad()
def learned_h(
    model: InertiaModel,
    history: np.ndarray,
    q: np.ndarray,
    *,
    dtype: torch.dtype = torch.float64,
    batch_size: int = 1024,
    z_first: np.ndarray | None = None,
) -> np.ndarray:
    """``H~(q_k, z_k)`` (K, nq, nq) [kg·m²] with ``z_k = model.encode(history_k)``.

    ``z_first`` (K, m) replaces the first ``m`` entries of every ``z_k`` (the taught payload
    entries given the truth, ``measure_inertia``'s ``payload_context``). ``dtype`` must match
    the model's parameters.
    """
    out = []
    for a in range(0, q.shape[0], batch_size):
        h = torch.from_numpy(np.ascontiguousarray(history[a : a + batch_size])).to(dtype)
        qk = torch.from_numpy(np.ascontiguousarray(q[a : a + batch_size])).to(dtype)
        z = model.encode(h)
        if z_first is not None:
            first = torch.from_numpy(np.ascontiguousarray(z_first[a : a + batch_size]))
            z = torch.cat([first.to(z.dtype), z[:, first.shape[1] :]], dim=1)
        out.append(model.delan.mass_matrix(qk, z).double().numpy())
    return np.concatenate(out) if out else np.empty((0, q.shape[1], q.shape[1]))


def _quartiles(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-column (25 %, 50 %, 75 %) of ``x`` (K, n) ignoring NaN; NaN where a column is
    all NaN."""
    if x.shape[0] == 0 or np.all(np.isnan(x)):
        nan = np.full(x.shape[1:], np.nan)
        return nan, nan.copy(), nan.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column gives NaN
        q25, q50, q75 = np.nanpercentile(x, [25.0, 50.0, 75.0], axis=0)
    return q25, q50, q75


@dataclass(frozen=True)
class InertiaStats:
    """Per-joint statistics of ``H~`` against ``ΔH`` over K states (arrays are (nq,)).

    Attributes:
        n_states: K.
        share_q25, share_median, share_q75: quartiles of ``H~_ii / ΔH_ii`` [-].
        big_share_q25, big_share_median, big_share_q75: the same over the states with
            ``ΔH_ii > tiny`` (NaN where none).
        n_big: states with ``ΔH_ii > tiny`` per joint.
        tiny: that threshold [kg·m²].
        row_err_median: median ``||(H~ - ΔH)_i,:|| / ||ΔH_i,:||`` [-].
        frob_err_q25, frob_err_median, frob_err_q75: quartiles of
            ``||H~ - ΔH||_F / ||ΔH||_F`` [-] (scalars).
        delta_h_median, learned_h_median: medians of ``ΔH_ii`` and ``H~_ii`` [kg·m²].
    """

    n_states: int
    share_q25: np.ndarray
    share_median: np.ndarray
    share_q75: np.ndarray
    big_share_q25: np.ndarray
    big_share_median: np.ndarray
    big_share_q75: np.ndarray
    n_big: np.ndarray
    tiny: float
    row_err_median: np.ndarray
    frob_err_q25: float
    frob_err_median: float
    frob_err_q75: float
    delta_h_median: np.ndarray
    learned_h_median: np.ndarray

    def to_json_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                out[k] = [None if not np.isfinite(x) else float(x) for x in v.astype(float)]
            else:
                out[k] = None if isinstance(v, float) and not np.isfinite(v) else v
        out["n_big"] = [int(x) for x in self.n_big]
        return out


def inertia_stats(
    H_learned: np.ndarray, delta_h: np.ndarray, *, tiny: float = TINY_DELTA_H
) -> InertiaStats:
    """Statistics of ``H_learned`` against ``delta_h``, both (K, nq, nq) [kg·m²].

    A state whose ``ΔH_ii`` is 0 (no payload) gives no ``share_i``; one with ``ΔH = 0``
    gives no ``frob_err``.
    """
    H = np.asarray(H_learned, dtype=np.float64)
    D = np.asarray(delta_h, dtype=np.float64)
    if H.shape != D.shape or H.ndim != 3 or H.shape[1] != H.shape[2]:
        raise ValueError(f"H_learned {H.shape} and delta_h {D.shape} must both be (K, nq, nq)")
    dH_diag = np.diagonal(D, axis1=1, axis2=2)
    H_diag = np.diagonal(H, axis1=1, axis2=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(dH_diag > 0.0, H_diag / dH_diag, np.nan)
        big = np.where(dH_diag > tiny, share, np.nan)
        row_norm = np.linalg.norm(D, axis=2)
        row_err = np.where(row_norm > 0.0, np.linalg.norm(H - D, axis=2) / row_norm, np.nan)
        frob = np.linalg.norm(D, axis=(1, 2))
        frob_err = np.where(frob > 0.0, np.linalg.norm(H - D, axis=(1, 2)) / frob, np.nan)
    s25, s50, s75 = _quartiles(share)
    b25, b50, b75 = _quartiles(big)
    f25, f50, f75 = _quartiles(frob_err[:, None])
    return InertiaStats(
        n_states=int(H.shape[0]),
        share_q25=s25,
        share_median=s50,
        share_q75=s75,
        big_share_q25=b25,
        big_share_median=b50,
        big_share_q75=b75,
        n_big=np.sum(dH_diag > tiny, axis=0).astype(np.int64),
        tiny=float(tiny),
        row_err_median=_quartiles(row_err)[1],
        frob_err_q25=float(f25[0]),
        frob_err_median=float(f50[0]),
        frob_err_q75=float(f75[0]),
        delta_h_median=_quartiles(dH_diag)[1],
        learned_h_median=_quartiles(H_diag)[1],
    )


@dataclass(frozen=True)
class InertiaReport:
    """The measurement on one dataset: overall and per-environment statistics.

    Attributes:
        dataset, world, robot, joint_names: what was measured.
        states: the states used.
        delta_h, learned: (K, nq, nq) exact ``ΔH`` and learned ``H~`` [kg·m²].
        overall: statistics over all states.
        per_env: env id -> statistics over that environment's states.
        env_payloads: env id -> (mass [kg], com [m]).
    """

    dataset: str
    world: str
    robot: str
    joint_names: tuple[str, ...]
    states: InertiaStates
    delta_h: np.ndarray
    learned: np.ndarray
    overall: InertiaStats
    per_env: dict[int, InertiaStats] = field(default_factory=dict)
    env_payloads: dict[int, tuple[float, tuple[float, float, float]]] = field(default_factory=dict)

    @property
    def env_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self.per_env))

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "dataset": self.dataset,
            "world": self.world,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "n_states": len(self.states),
            "envs": [
                {"env_id": e, "payload_mass": m, "payload_com": list(c)}
                for e, (m, c) in sorted(self.env_payloads.items())
            ],
            "overall": self.overall.to_json_dict(),
            "per_env": {str(e): s.to_json_dict() for e, s in sorted(self.per_env.items())},
        }


def measure_inertia(
    model: InertiaModel,
    path: str | os.PathLike[str],
    *,
    min_mass: float = 1.0,
    samples: int = 200,
    seed: int = 0,
    tiny: float = TINY_DELTA_H,
    dtype: torch.dtype = torch.float64,
    payload_context: PayloadStandardisation | None = None,
) -> InertiaReport:
    """Learned ``H~`` against the exact payload ``ΔH`` at validation states of ``path``.

    The nominal model is ``NominalModel.for_world(robot, world)`` of the dataset's robot and
    world (the rotor inertia, present in both terms of ``ΔH``, cancels).

    Args:
        model: the trained model (parameters in ``dtype``).
        path: the collected dataset (its train/val split).
        min_mass: only validation environments with payload mass >= this [kg].
        samples: states per environment.
        seed: state selection.
        tiny: ``ΔH_ii`` threshold [kg·m²] of the non-tiny share.
        payload_context: for a run taught the payload (``context_supervision``), its
            standardisation: the taught entries of ``z_k`` are then the state's true payload
            (``cadelac eval -o context=payload``'s context), the others the encoder's.
    """
    attrs = validate_dataset(path)
    spec = get_robot(attrs.robot)
    nominal = NominalModel.for_world(spec, attrs.world)
    states = sample_val_states(
        path, int(model.config.n_history), min_mass=min_mass, samples=samples, seed=seed
    )
    delta = payload_delta_h(nominal, states.q, states.payload_mass, states.payload_com)
    z_first = (
        None
        if payload_context is None
        else payload_context.apply(point_mass(states.payload_mass, states.payload_com))
    )
    H = learned_h(model, states.history, states.q, dtype=dtype, z_first=z_first)
    per_env: dict[int, InertiaStats] = {}
    payloads: dict[int, tuple[float, tuple[float, float, float]]] = {}
    for env in np.unique(states.env_id):
        sel = states.env_id == env
        per_env[int(env)] = inertia_stats(H[sel], delta[sel], tiny=tiny)
        i = int(np.flatnonzero(sel)[0])
        c = states.payload_com[i]
        payloads[int(env)] = (
            float(states.payload_mass[i]),
            (float(c[0]), float(c[1]), float(c[2])),
        )
    return InertiaReport(
        dataset=str(path),
        world=attrs.world,
        robot=attrs.robot,
        joint_names=tuple(attrs.joint_names),
        states=states,
        delta_h=delta,
        learned=H,
        overall=inertia_stats(H, delta, tiny=tiny),
        per_env=per_env,
        env_payloads=payloads,
    )
