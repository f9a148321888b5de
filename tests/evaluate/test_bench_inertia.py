"""``cadelac.evaluate.inertia`` (bench/bench_inertia.py): learned H~ against the payload's ΔH.

A tiny collection (2 payloads of 1.5-2 kg + the unloaded arm, 2 × 1 s each) and a smoke run
check that the measurement runs on a real model; fake models whose H~ is ``s · m J_cᵀ J_c``
(the payload point's Jacobian, computed here independently of the CRBA the module uses) check
the physics: s = 1 must give shares of 1 and no error, s = 0.5 shares of 0.5.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import torch
from torch import Tensor

from cadelac.collect import CollectConfig, collect
from cadelac.dynamics import ModelConfig, load_model
from cadelac.errors import DatasetError
from cadelac.evaluate.inertia import (
    inertia_stats,
    measure_inertia,
    payload_delta_h,
    sample_val_states,
)
from cadelac.io import open_dataset
from cadelac.io.payload_context import PayloadStandardisation
from cadelac.robot import NominalModel, Payload, get_robot
from cadelac.training import train_from_cli

N_H = ModelConfig().n_history


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("inertia")
    cfg = CollectConfig(envs=2, trajs=2, duration=1.0, mass_range=(1.5, 2.0), val_fraction=0.4)
    collect(cfg, d / "data.h5", workers=1)
    train_from_cli(d / "data.h5", d / "run", preset="smoke")
    return d / "data.h5", d / "run"


def _val_payload(path: Path) -> Payload:
    with open_dataset(path) as ds:
        (env,) = ds.val_envs
        ep = next(ds.episodes("val"))
        assert ep.env_id == env
        return Payload(ep.payload_mass, tuple(float(c) for c in ep.payload_com))  # type: ignore[arg-type]


def point_mass_inertia(q: np.ndarray, payload: Payload) -> np.ndarray:
    """``m J_cᵀ J_c`` (nq, nq) with ``J_c = J_v - [R c]_x J_w`` the linear Jacobian of the
    payload point (``c`` in the end-effector frame of rotation ``R``)."""
    spec = get_robot("panda")
    base = NominalModel(spec)  # no rotor inertia: it must cancel in the module's ΔH
    model, data = base.model, base.data
    pin.framesForwardKinematics(model, data, q)
    J = pin.computeFrameJacobian(model, data, q, base.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
    r = data.oMf[base.ee_frame_id].rotation @ payload.com_array
    Jc = J[:3] - pin.skew(r) @ J[3:]
    return payload.mass * Jc.T @ Jc  # type: ignore[no-any-return]


class _FakeDeLaN:
    def __init__(self, payload: Payload, scale: float) -> None:
        self.payload, self.scale = payload, scale

    def mass_matrix(self, q: Tensor, z: Tensor) -> Tensor:
        H = [self.scale * point_mass_inertia(qk, self.payload) for qk in q.double().numpy()]
        return torch.from_numpy(np.stack(H))


class FakeModel:
    """H~ = scale · (the val payload's exact inertia); records the histories it is given."""

    def __init__(self, payload: Payload, scale: float) -> None:
        self.config = ModelConfig()
        self.delan = _FakeDeLaN(payload, scale)
        self.histories: list[np.ndarray] = []

    def encode(self, history: Tensor) -> Tensor:
        self.histories.append(history.double().numpy())
        return torch.zeros(history.shape[0], self.config.nz, dtype=history.dtype)


def test_states_are_the_training_windows(work: tuple[Path, Path]) -> None:
    data, _ = work
    states = sample_val_states(data, N_H, min_mass=1.0, samples=40, seed=1)
    assert len(states) == 40 and states.history.shape == (40, N_H, 21)
    assert len(set(states.episode)) == 2  # spread over both episodes of the val env
    with open_dataset(data) as ds:
        eps = {ep.name: ep for ep in ds.episodes("val")}
    for j, (name, k) in enumerate(zip(states.episode, states.row, strict=True)):
        ep = eps[name]
        assert N_H <= k < ep.num_samples
        np.testing.assert_array_equal(states.q[j], ep.q[k])
        feats = np.concatenate([ep.q, ep.qd, ep.tau_res], axis=1)
        np.testing.assert_array_equal(states.history[j], feats[k - N_H : k])
        assert states.payload_mass[j] == ep.payload_mass >= 1.5
    with pytest.raises(DatasetError, match="payload mass >= 10"):
        sample_val_states(data, N_H, min_mass=10.0)


def test_delta_h_is_the_point_mass_inertia(work: tuple[Path, Path]) -> None:
    data, _ = work
    payload = _val_payload(data)
    states = sample_val_states(data, N_H, samples=5)
    nominal = NominalModel.for_world(get_robot("panda"), "realistic")
    dH = payload_delta_h(nominal, states.q, states.payload_mass, states.payload_com)
    for k in range(len(states)):
        np.testing.assert_allclose(dH[k], point_mass_inertia(states.q[k], payload), atol=1e-10)
        assert np.linalg.eigvalsh(dH[k]).min() > -1e-10  # a point mass adds PSD inertia


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_exact_fake_model_keeps_its_share(work: tuple[Path, Path], scale: float) -> None:
    data, _ = work
    fake = FakeModel(_val_payload(data), scale)
    report = measure_inertia(fake, data, samples=30, seed=2)
    s = report.overall
    assert s.n_states == 30 and report.world == "realistic"
    np.testing.assert_allclose(s.share_median, scale, rtol=1e-9)
    np.testing.assert_allclose(s.share_q25, scale, rtol=1e-9)
    np.testing.assert_allclose(s.share_q75, scale, rtol=1e-9)
    np.testing.assert_allclose(s.row_err_median, 1.0 - scale, atol=1e-9)
    assert s.frob_err_median == pytest.approx(1.0 - scale, abs=1e-9)
    big = s.n_big > 0
    assert big.any()
    np.testing.assert_allclose(s.big_share_median[big], scale, rtol=1e-9)
    # The model saw exactly the selected windows.
    np.testing.assert_array_equal(np.concatenate(fake.histories), report.states.history)


def test_smoke_trained_model(work: tuple[Path, Path]) -> None:
    data, run = work
    model = load_model(run, dtype=torch.float64)
    report = measure_inertia(model, data, samples=25)
    s = report.overall
    assert s.n_states == 25 and list(report.per_env) == [int(report.states.env_id[0])]
    for a in (s.share_median, s.share_q25, s.share_q75, s.row_err_median, s.learned_h_median):
        assert a.shape == (7,) and np.all(np.isfinite(a))
    assert np.all(s.share_q25 <= s.share_median) and np.all(s.share_median <= s.share_q75)
    assert np.all(s.delta_h_median > 0) and np.isfinite(s.frob_err_median)
    # H~ = L Lᵀ is positive definite.
    assert np.linalg.eigvalsh(report.learned).min() > 0.0
    d = report.to_json_dict()
    assert d["n_states"] == 25 and len(d["overall"]["share_median"]) == 7


def test_stats_skip_joints_without_payload_inertia() -> None:
    D = np.zeros((4, 2, 2))
    D[:, 0, 0] = [1.0, 2.0, 4.0, 1e-4]  # joint 1: one tiny entry; joint 2: none
    H = 0.8 * D
    s = inertia_stats(H, D, tiny=1e-3)
    assert s.share_median[0] == pytest.approx(0.8) and np.isnan(s.share_median[1])
    assert list(s.n_big) == [3, 0] and np.isnan(s.big_share_median[1])
    assert s.frob_err_median == pytest.approx(0.2)
    with pytest.raises(ValueError):
        inertia_stats(H[:, :1], D)


class _MassFromContext:
    """H~ = m(z) · J_cᵀ J_c of a unit mass at the val payload's CoM, with the mass read
    back from the taught entry ``z_1 = (m - mean) · scale``."""

    def __init__(self, payload: Payload, standard: PayloadStandardisation) -> None:
        self.unit = Payload(1.0, payload.com)
        self.standard = standard

    def mass_matrix(self, q: Tensor, z: Tensor) -> Tensor:
        m = z[:, 0].double().numpy() / self.standard.scale[0] + self.standard.mean[0]
        qs = q.double().numpy()
        H = [mk * point_mass_inertia(qk, self.unit) for mk, qk in zip(m, qs, strict=True)]
        return torch.from_numpy(np.stack(H))


def test_the_payload_context_gives_the_taught_entries_the_true_payload(
    work: tuple[Path, Path],
) -> None:
    """With the encoder saying 0 (the training mean, 1 kg here) the share is 1 kg / m; with
    ``payload_context`` the model reads the true mass from z_1 and keeps all of it."""
    data, _ = work
    payload = _val_payload(data)
    standard = PayloadStandardisation((1.0, 0.0, 0.0, 0.0), (2.0, 1.0, 1.0, 1.0))
    fake = FakeModel(payload, 1.0)
    fake.delan = _MassFromContext(payload, standard)  # type: ignore[assignment]
    encoded = measure_inertia(fake, data, samples=20, seed=2).overall
    told = measure_inertia(fake, data, samples=20, seed=2, payload_context=standard).overall
    np.testing.assert_allclose(encoded.share_median, 1.0 / payload.mass, rtol=1e-9)
    np.testing.assert_allclose(told.share_median, 1.0, rtol=1e-9)
    assert told.frob_err_median == pytest.approx(0.0, abs=1e-9)
