"""Training: windows, noise, the loop's run directory, determinism, resume, failure modes, CLI.

The dataset is synthetic but physical: the residual of a point-mass payload on the Panda,
``tau_res = RNEA_payload(q, qd, qdd) - RNEA_nominal(q, qd, qdd)``, along sinusoids. The
model is shrunk (``TINY``) so that every run takes well under a second.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from cadelac.dynamics import ContextualDeLaN, ModelConfig, export_residual, load_model
from cadelac.errors import ConfigError, DatasetError, RunDirError
from cadelac.io import REQUIRED_ARRAYS, DatasetAttrs, DatasetBuilder, EpisodeRecord, open_dataset
from cadelac.io.payload_context import PayloadStandardisation
from cadelac.robot import NominalModel, Payload, get_robot
from cadelac.training import NoiseConfig, TrainingDivergedError, resolve_config, train
from cadelac.training import objective as objective_module
from cadelac.training.data import WindowSet, load_training_data
from cadelac.training.loop import context_mean_guess_rmse, context_rmse
from cadelac.training.noise import NoiseAugmenter

TINY: dict[str, Any] = {
    "model": {"hidden": [8], "nz": 2, "lstm_hidden": 4, "lstm_layers": 1, "n_history": 5},
    "batch_size": 64,
    "epochs": 2,
    "lr": 3e-3,
    "threads": 1,
}
T = 40


def _episode(nominal: NominalModel, env: int, traj: int, payload: Payload) -> EpisodeRecord:
    rng = np.random.default_rng(100 * env + traj)
    t = 0.02 * np.arange(T)
    a, w, phi = rng.uniform(0.1, 0.4, 7), rng.uniform(1, 3, 7), rng.uniform(0, 6, 7)
    arg = w * t[:, None] + phi
    q = nominal.spec.q0 + a * np.sin(arg)
    qd, qdd = a * w * np.cos(arg), -a * w**2 * np.sin(arg)
    tau_nom = nominal.rnea_batch(q, qd, qdd)
    tau = nominal.with_payload(payload).rnea_batch(q, qd, qdd)
    arrays = {
        "q": q,
        "qd": qd,
        "qdd": qdd,
        "qdd_true": qdd,
        "tau": tau,
        "tau_nom": tau_nom,
        "tau_res": tau - tau_nom,
        "q_ref": q,
        "qd_ref": qd,
        "qdd_ref": qdd,
    }
    assert set(arrays) == set(REQUIRED_ARRAYS)
    return EpisodeRecord(
        env_id=env,
        traj_id=traj,
        payload_mass=payload.mass,
        payload_com=payload.com_array,
        seed=traj,
        q0=q[0],
        t=t,
        coeff_a=np.zeros((5, 7)),
        coeff_b=np.zeros((5, 7)),
        **arrays,
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory, panda_nominal: NominalModel) -> Path:
    path = tmp_path_factory.mktemp("data") / "payloads.h5"
    attrs = DatasetAttrs(
        robot="panda", dt=0.02, joint_names=panda_nominal.spec.joint_names, config={}, seed=0
    )
    b = DatasetBuilder(path, attrs)
    payloads = {0: Payload(), 1: Payload(1.0, (0.0, 0.0, 0.05)), 2: Payload(2.0, (0.05, 0, 0.1))}
    payloads[3] = Payload(1.5, (0.0, 0.05, 0.08))
    for env, p in payloads.items():
        b.write_env(env, [_episode(panda_nominal, env, k, p) for k in range(2)])
    return b.finalize([0, 1, 2], [3])


def _cfg(**kw: Any):
    return resolve_config("quick", TINY | kw)


def _weights(run: Path, which: str = "last") -> dict[str, torch.Tensor]:
    return load_model(run, which).state_dict()


def _assert_same_metrics(full_run: Path, cut_run: Path) -> None:
    """The two runs' ``metrics.csv`` agree, epoch by epoch, on the loss and its terms."""
    full, cut = (list(csv.DictReader((r / "metrics.csv").open())) for r in (full_run, cut_run))
    assert len(full) == len(cut)
    for a, b in zip(full, cut, strict=True):
        for k in ("train_loss", "train_fit", "train_context_supervision", "val_loss"):
            assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-9, abs=1e-12), (k, a, b)


def _paper_terms(row: dict[str, str]) -> float:
    """A ``metrics.csv`` row's sum of the paper's loss terms (all but the supervision)."""
    return sum(
        float(row[k]) for k in ("train_fit", "train_inertia_prior", "train_self_motion_prior")
    )


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# --------------------------------------------------------------------------- data and noise


def test_history_windows_are_the_samples_before_and_stay_in_episodes(dataset: Path) -> None:
    data = load_training_data(dataset, nq=7, n_history=5)
    ws = data.train
    assert len(ws) == 6 * (T - 5)  # 3 train envs x 2 episodes, first n_h samples have no history
    b = ws.batch(ws.targets)
    rows = ws.targets
    torch.testing.assert_close(b.history[:, -1], ws.features[rows - 1])
    torch.testing.assert_close(b.history[:, 0], ws.features[rows - 5])
    expected = torch.stack([ws.features[rows - 5 + i] for i in range(5)], dim=1)
    assert torch.equal(b.history, expected)  # every step, in order
    torch.testing.assert_close(b.q, ws.features[rows, :7])
    torch.testing.assert_close(b.tau_res, ws.features[rows, 14:])
    # No window reaches back into the previous episode (rows 0..T-1 form episode 0).
    episode = torch.div(rows - 5, T, rounding_mode="floor")
    assert torch.equal(episode, torch.div(rows, T, rounding_mode="floor"))
    assert data.val_envs == (3,) and 0 in data.train_envs


def test_a_lead_ends_the_history_earlier_and_never_leaves_the_episode(dataset: Path) -> None:
    ws = load_training_data(dataset, nq=7, n_history=5).train
    rows = ws.targets
    assert torch.equal(ws.batch(rows, lead=torch.zeros_like(rows)).history, ws.batch(rows).history)
    lead = torch.full_like(rows, 3)
    b = ws.batch(rows, lead=lead)
    # Episodes are T rows long and start at multiples of T: the allowed lead is k mod T - n_h.
    allowed = torch.minimum(lead, rows % T - 5)
    assert torch.equal(ws.max_lead(rows), rows % T - 5)
    torch.testing.assert_close(b.history[:, -1], ws.features[rows - 1 - allowed])
    torch.testing.assert_close(b.history[:, 0], ws.features[rows - 5 - allowed])
    # The target and the DeLaN's inputs stay at the target row.
    torch.testing.assert_close(b.q, ws.features[rows, :7])
    torch.testing.assert_close(b.tau_res, ws.features[rows, 14:])
    first = rows - 5 - allowed
    assert torch.equal(
        torch.div(first, T, rounding_mode="floor"), torch.div(rows, T, rounding_mode="floor")
    )
    assert bool((allowed < 3).any()) and bool((allowed == 3).any())  # clipped near the starts


def test_midpoint_pairing_fits_the_step_mean_state_and_keeps_the_history(
    dataset: Path, panda_nominal: NominalModel
) -> None:
    sample = load_training_data(dataset, nq=7, n_history=5).train
    mid = load_training_data(dataset, nq=7, n_history=5, accel_pairing="midpoint").train
    rows = sample.targets
    bs, bm = sample.batch(rows), mid.batch(rows)
    assert torch.equal(bm.history, bs.history) and torch.equal(bm.qdd, bs.qdd)
    f = sample.features.double().numpy()
    nxt = rows.numpy() + 1
    nxt[(rows.numpy() + 1) % T == 0] -= 1  # an episode's last row keeps its own state
    q_mid = 0.5 * (f[rows, :7] + f[nxt, :7])
    qd_mid = 0.5 * (f[rows, 7:14] + f[nxt, 7:14])
    tau = f[rows, 14:] + panda_nominal.rnea_batch(
        f[rows, :7], f[rows, 7:14], bs.qdd.double().numpy()
    )
    res = tau - panda_nominal.rnea_batch(q_mid, qd_mid, bs.qdd.double().numpy())
    np.testing.assert_allclose(bm.q.numpy(), q_mid, atol=1e-6)
    np.testing.assert_allclose(bm.qd.numpy(), qd_mid, atol=1e-6)
    np.testing.assert_allclose(bm.tau_res.numpy(), res, atol=1e-3)
    torch.testing.assert_close(mid.target_rms(), bm.tau_res.square().mean(0).sqrt())
    with pytest.raises(ValueError, match="accel_pairing"):
        load_training_data(dataset, nq=7, n_history=5, accel_pairing="centre")


def test_midpoint_pairing_is_second_order_on_the_simulated_arm(tmp_path: Path) -> None:
    """Unloaded, frictionless and noise-free, the residual is the 50 Hz difference quotient's
    error alone: first order in dt at the sample's state, second order at the step's mean."""
    from cadelac.collect.config import CollectConfig
    from cadelac.collect.runner import collect
    from cadelac.sim.world import SimConfig
    from cadelac.training.data import _windows

    path = tmp_path / "unloaded.h5"
    sim = SimConfig(friction_scale=0.0, q_noise_std=0.0, qd_noise_std=0.0)
    collect(CollectConfig(envs=0, trajs=1, duration=2.0, sim=sim), path, workers=1)
    nominal = NominalModel.for_world(get_robot("panda"), "realistic")
    sample = _windows(path, "train", 15).target_rms()
    mid = _windows(path, "train", 15, nominal).target_rms()
    assert float(sample[:6].min()) > 5e-3  # the sample pairing's error is there to remove
    assert float((mid / sample).max()) < 0.25


def test_a_context_lead_trains_another_model_and_zero_is_the_paper_loss(
    dataset: Path, tmp_path: Path
) -> None:
    train(dataset, tmp_path / "paper", _cfg())
    train(dataset, tmp_path / "zero", _cfg(context_lead=0))
    train(dataset, tmp_path / "lead", _cfg(context_lead=10))
    assert _same(_weights(tmp_path / "paper"), _weights(tmp_path / "zero"))
    assert not _same(_weights(tmp_path / "paper"), _weights(tmp_path / "lead"))
    stored = yaml.safe_load((tmp_path / "lead" / "config.yaml").read_text())
    assert stored["context_lead"] == 10
    with pytest.raises(ConfigError, match="context_lead"):
        _cfg(context_lead=-1)


def test_the_midpoint_pairing_trains_another_model_and_sample_is_the_paper_loss(
    dataset: Path, tmp_path: Path
) -> None:
    train(dataset, tmp_path / "paper", _cfg())
    train(dataset, tmp_path / "sample", _cfg(accel_pairing="sample"))
    train(dataset, tmp_path / "mid", _cfg(accel_pairing="midpoint"))
    assert _same(_weights(tmp_path / "paper"), _weights(tmp_path / "sample"))
    assert not _same(_weights(tmp_path / "paper"), _weights(tmp_path / "mid"))
    assert all(bool(torch.isfinite(w).all()) for w in _weights(tmp_path / "mid").values())
    with pytest.raises(ConfigError, match="accel_pairing"):
        _cfg(accel_pairing="centre")


def test_nominal_inertia_rows_are_the_mass_matrix_at_the_delans_state(
    dataset: Path, panda_nominal: NominalModel
) -> None:
    for pairing in ("sample", "midpoint"):
        ws = load_training_data(
            dataset, nq=7, n_history=5, accel_pairing=pairing, nominal_inertia=True
        ).val
        rows = ws.targets[::7]
        b = ws.batch(rows)
        assert b.h_nom is not None
        want = panda_nominal.mass_matrix_batch(b.q.double().numpy())
        np.testing.assert_allclose(b.h_nom.double().numpy(), want, rtol=1e-5, atol=1e-6)
    assert load_training_data(dataset, nq=7, n_history=5).train.h_nom is None


def test_the_acceleration_noise_correction_trains_and_validates_the_corrected_fit(
    dataset: Path, tmp_path: Path
) -> None:
    from cadelac.training.loop import evaluate
    from cadelac.training.objective import accel_noise_correction

    var = [0.2] * 7
    train(dataset, tmp_path / "paper", _cfg())
    train(dataset, tmp_path / "eiv", _cfg(accel_noise_correction=True, accel_noise_var=var))
    assert not _same(_weights(tmp_path / "paper"), _weights(tmp_path / "eiv"))
    # the logged validation loss is the raw normalised fit minus the noise's expected share
    model = load_model(tmp_path / "eiv", "last").eval()
    val = load_training_data(dataset, nq=7, n_history=5, nominal_inertia=True).val
    b = val.batch(val.targets)
    with torch.no_grad():
        z = model.encode(b.history)
        tau, H = model.delan.inverse_dynamics_and_inertia(b.q, b.qd, b.qdd, z)
        s = model.tau_res_scale
        raw = float(((tau - b.tau_res) / s).square().mean())
        share = float(accel_noise_correction(H, b.h_nom, torch.tensor(var), None, s))
    last = list(csv.DictReader((tmp_path / "eiv" / "metrics.csv").open()))[-1]
    assert share > 0.0
    assert float(last["val_loss"]) == pytest.approx(raw - share, rel=1e-4)
    loss, _ = evaluate(model, val, 8192, torch.tensor(var))
    assert loss == pytest.approx(raw - share, rel=1e-4)


def test_the_noise_correction_reads_the_collections_sensor_noise_or_refuses(
    dataset: Path, tmp_path: Path, panda_nominal: NominalModel
) -> None:
    from cadelac.training.data import accel_noise_variance

    # the fixture records no collection config: refused before the run directory is written
    with pytest.raises(DatasetError, match="qd_noise_std"):
        train(dataset, tmp_path / "refused", _cfg(accel_noise_correction=True))
    assert not (tmp_path / "refused").exists()
    noisy = tmp_path / "noisy.h5"
    attrs = DatasetAttrs(
        robot="panda",
        dt=0.02,
        joint_names=panda_nominal.spec.joint_names,
        config={"sim": {"qd_noise_std": 0.005, "world": "realistic"}},
        seed=0,
    )
    b = DatasetBuilder(noisy, attrs)
    b.write_env(0, [_episode(panda_nominal, 0, 0, Payload())])
    b.write_env(1, [_episode(panda_nominal, 1, 0, Payload(1.0, (0.0, 0.0, 0.05)))])
    b.finalize([0], [1])
    np.testing.assert_allclose(accel_noise_variance(noisy, 7), [2 * 0.005**2 / 0.02**2] * 7)
    with pytest.raises(ConfigError, match="one value per joint"):
        _cfg(accel_noise_correction=True, accel_noise_var=[0.1] * 6)
    with pytest.raises(ConfigError, match="accel_noise_correction"):
        _cfg(accel_noise_var=[0.1] * 7)
    with pytest.raises(ConfigError):
        _cfg(accel_noise_correction=True, accel_noise_var=[-0.1] * 7)


def test_a_run_stored_before_a_config_key_existed_still_resumes(
    dataset: Path, tmp_path: Path
) -> None:
    run = tmp_path / "old"
    train(dataset, run, _cfg(epochs=1))
    stored = yaml.safe_load((run / "config.yaml").read_text())
    del stored["context_lead"]  # what a run from before the key holds
    (run / "config.yaml").write_text(yaml.safe_dump(stored))
    train(dataset, run, _cfg(epochs=2), resume=True)
    assert len(list(csv.DictReader((run / "metrics.csv").open()))) == 2


def test_dataset_that_does_not_fit_the_model_is_refused(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="joints"):
        load_training_data(dataset, nq=6, n_history=5)
    with pytest.raises(DatasetError, match="n_h"):
        load_training_data(dataset, nq=7, n_history=T)
    bogus = tmp_path / "x.h5"
    bogus.write_bytes(b"not hdf5")
    with pytest.raises(DatasetError):
        load_training_data(bogus, nq=7, n_history=5)


def test_noise_has_the_configured_variances_where_documented() -> None:
    cfg = NoiseConfig()
    aug = NoiseAugmenter(cfg, torch.device("cpu"), torch.float64)
    N, n_h = 20000, 3
    features = torch.zeros(N, 21, dtype=torch.float64)
    windows = WindowSet(features, torch.zeros(N, 7, dtype=torch.float64), torch.arange(n_h, N), n_h)
    measured = aug.noisy_features(features, torch.Generator().manual_seed(0))
    rows = torch.arange(n_h, N)
    noisy = aug(windows.batch(rows, measured), torch.Generator().manual_seed(1))
    clean = windows.batch(rows)
    assert torch.equal(noisy.q, clean.q)
    for got, var in (
        (noisy.qd, cfg.var_qd),
        (noisy.qdd, cfg.var_qdd),
        (noisy.tau_res, cfg.var_tau),
        (noisy.history[:, :, 7:14].reshape(-1, 7), cfg.var_qd),
        (noisy.history[:, :, 14:].reshape(-1, 7), cfg.var_tau_res),
    ):
        np.testing.assert_allclose(got.var(0).numpy(), var, rtol=0.05)
    assert torch.equal(noisy.history[:, :, :7], clean.history[:, :, :7])
    # measurement noise belongs to the sample: overlapping windows see the same values, and
    # the DeLaN's qd is the one the next window's history holds
    torch.testing.assert_close(noisy.history[1:, :-1], noisy.history[:-1, 1:], rtol=0, atol=0)
    torch.testing.assert_close(noisy.qd[:-1], noisy.history[1:, -1, 7:14], rtol=0, atol=0)
    # the target's noise is per window, independent of the history's residual torque
    assert not torch.equal(noisy.tau_res[:-1], noisy.history[1:, -1, 14:])
    off = NoiseAugmenter(NoiseConfig(enabled=False), torch.device("cpu"), torch.float64)
    assert off(clean, torch.Generator()) is clean
    assert off.noisy_features(features, torch.Generator()) is features


def test_config_layers_and_validation() -> None:
    cfg = resolve_config("paper")
    assert (cfg.epochs, cfg.batch_size, cfg.lr, cfg.model.n_history, cfg.model.eps) == (
        3000,
        1024,
        5e-4,
        15,
        0.1,  # the paper's (0.01 with --config deviations)
    )
    assert cfg.model.hidden == (30, 20) and (cfg.model.lstm_layers, cfg.model.lstm_hidden) == (
        5,
        10,
    )
    assert resolve_config("quick", {"lr": 1e-3}, epochs=7).epochs == 7
    with pytest.raises(ConfigError, match="preset"):
        resolve_config("fast")
    with pytest.raises(ConfigError, match="unknown"):
        resolve_config("quick", {"learning_rate": 1.0})
    with pytest.raises(ConfigError, match="entries"):
        resolve_config("quick", {"model": {"nq": 6}})


# --------------------------------------------------------------------------- the loop


def test_run_directory_contents(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = train(dataset, run, _cfg(inertia_penalty=1e-3))  # a prior term to add up
    for name in ("config.yaml", "meta.json", "metrics.csv", "loss_curve.png", "train_results.json"):
        assert (run / name).is_file(), name
    assert (run / "loss_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stored = yaml.safe_load((run / "config.yaml").read_text())
    assert stored["model"]["n_history"] == 5 and stored["lr"] == 3e-3
    meta = json.loads((run / "meta.json").read_text())
    assert meta["seed"] == 0 and len(meta["extra"]["dataset_fingerprint"]) == 64
    assert meta["packages"]["torch"]
    res = json.loads((run / "train_results.json").read_text())
    assert len(res["val_rmse_model"]) == 7 and res["epochs"] == 2
    # Nominal predicts zero residual: its RMSE is the RMS of the validation tau_res.
    val = load_training_data(dataset, 7, 5).val
    expected = val.features[val.targets, 14:].double().square().mean(0).sqrt()
    np.testing.assert_allclose(result.val_rmse_nominal, expected.numpy(), rtol=1e-6)
    assert max(result.val_rmse_nominal) > 1.0  # the payloads make a real residual
    rows = (run / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and "val_rmse_panda_joint7" in rows[0]
    # The loss per term: the weighted fit and priors add up to the training loss.
    for row in csv.DictReader((run / "metrics.csv").open()):
        terms = [float(row[f"train_{k}"]) for k in objective_module.LOSS_TERMS]
        assert sum(terms) == pytest.approx(float(row["train_loss"]), rel=1e-5)
        assert terms[0] > 0 and terms[1] > 0  # the fit, and the inertia prior set above
    # Checkpoints are weights-only loadable and export to CasADi.
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert state["epoch"] == 2 and state["batch"] == 0
    ex = export_residual(load_model(run))
    assert np.array(ex.tau_res(np.zeros(7), np.zeros(7), np.zeros(7), np.zeros(2))).shape == (7, 1)
    with pytest.raises(RunDirError, match="--resume"):
        train(dataset, run, _cfg(inertia_penalty=1e-3))


def test_training_learns_the_payload_residual(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = train(dataset, run, _cfg(epochs=25, noise={"enabled": False}))
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    # 5x in 25 epochs: the loss includes the inertia prior, and H~ starts near zero.
    assert float(rows[-1]["train_loss"]) < 0.2 * float(rows[0]["train_loss"])
    assert float(rows[-1]["val_loss"]) < 0.5 * float(rows[0]["val_loss"])
    # On a payload never seen in training, the torque error energy is well below nominal's
    # (tiny model, 3 training envs: the accuracy goal itself is bench/bench_delan_accuracy.py).
    model, nominal = np.square(result.val_rmse_model), np.square(result.val_rmse_nominal)
    assert model.sum() < 0.75 * nominal.sum(), (model, nominal)


def test_training_is_deterministic_under_a_seed(dataset: Path, tmp_path: Path) -> None:
    train(dataset, tmp_path / "a", _cfg())
    train(dataset, tmp_path / "b", _cfg())
    train(dataset, tmp_path / "c", _cfg(seed=1))
    assert _same(_weights(tmp_path / "a"), _weights(tmp_path / "b"))
    assert not _same(_weights(tmp_path / "a"), _weights(tmp_path / "c"))


def test_resume_gives_the_uninterrupted_result(dataset: Path, tmp_path: Path) -> None:
    train(dataset, tmp_path / "full", _cfg(epochs=3))
    train(dataset, tmp_path / "part", _cfg(epochs=1))
    with pytest.raises(ConfigError, match="differs"):
        train(dataset, tmp_path / "part", _cfg(epochs=3, lr=1e-2), resume=True)
    train(dataset, tmp_path / "part", _cfg(epochs=3), resume=True)
    assert _same(_weights(tmp_path / "full"), _weights(tmp_path / "part"))
    full = (tmp_path / "full" / "metrics.csv").read_text().splitlines()
    part = (tmp_path / "part" / "metrics.csv").read_text().splitlines()
    strip = [lambda r: r.split(",")[:10]]  # drop timing columns
    assert [strip[0](r) for r in full] == [strip[0](r) for r in part]


class _InterruptAt:
    def __init__(self, epoch: int, batch: int) -> None:
        self.at = (epoch, batch)

    def on_start(self, epochs: int, start_epoch: int, batches_per_epoch: int) -> None:
        pass

    def on_batch(self, epoch: int, batch: int, loss: float, samples_per_s: float) -> None:
        if (epoch, batch) == self.at:
            signal.raise_signal(signal.SIGINT)

    def on_epoch(self, stats: Any) -> None:
        pass


def test_ctrl_c_saves_a_checkpoint_and_resume_continues_exactly(
    dataset: Path, tmp_path: Path
) -> None:
    train(dataset, tmp_path / "full", _cfg())
    with pytest.raises(KeyboardInterrupt, match="resume"):
        train(dataset, tmp_path / "cut", _cfg(), callbacks=_InterruptAt(1, 1))
    state = torch.load(tmp_path / "cut" / "checkpoints" / "last.pt", weights_only=True)
    assert (state["epoch"], state["batch"]) == (1, 2)  # mid-epoch 2, after its 2nd batch
    train(dataset, tmp_path / "cut", _cfg(), resume=True)
    assert _same(_weights(tmp_path / "full"), _weights(tmp_path / "cut"))
    _assert_same_metrics(tmp_path / "full", tmp_path / "cut")  # the interrupted epoch's too


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"n": 0}
    real = objective_module.objective_terms
    batches = math.ceil(6 * (T - 5) / 64)

    def poisoned(*args: Any) -> torch.Tensor:
        calls["n"] += 1
        terms = real(*args)
        return terms * float("nan") if calls["n"] > batches else terms

    monkeypatch.setattr(objective_module, "objective_terms", poisoned)
    with pytest.raises(TrainingDivergedError, match="epoch 2"):
        train(dataset, tmp_path / "run", _cfg(epochs=3))
    state = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert state["epoch"] == 1
    assert all(
        torch.isfinite(v).all() for v in load_model(tmp_path / "run", "last").state_dict().values()
    )


# --------------------------------------------------------------------------- CLI


def test_cli_train_renders_the_table_and_refuses_an_existing_run(
    dataset: Path, tmp_path: Path
) -> None:
    from cadelac_cli.main import app

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(TINY))
    run = tmp_path / "run"
    args = ["train", "--data", str(dataset), "--run", str(run), "--preset", "quick"]
    args += ["--config", str(cfg), "--epochs", "1", "--no-progress"]
    runner = CliRunner()
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "panda_joint7" in res.output and "RMSE" in res.output
    res = runner.invoke(app, args)
    assert res.exit_code == 2 and "already exists" in res.output
    res = runner.invoke(app, [*args[:-3], "--epochs", "2", "--resume", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert len((run / "metrics.csv").read_text().splitlines()) == 3
    res = runner.invoke(
        app, ["train", "--data", str(tmp_path / "none.h5"), "--run", str(tmp_path / "r2")]
    )
    assert res.exit_code == 2


def test_self_motion_prior_removes_inertia_along_the_self_motion(
    dataset: Path, tmp_path: Path, panda_nominal: NominalModel
) -> None:
    """With the physical prior the learned H~ along the self-motion direction shrinks (a
    payload adds none there; measured here: ratio to the nominal 1.43 -> 0.90 in 15 epochs)."""
    runs = {
        mu: train(dataset, tmp_path / f"mu{mu}", _cfg(epochs=15, self_motion_penalty=mu))
        for mu in (0.0, 1.0)
    }
    val = load_training_data(dataset, 7, 5).val
    batch = val.batch(val.targets[:256])
    n, h = panda_nominal.self_motion_batch(batch.q.double().numpy())
    along = {}
    for mu in runs:
        model = load_model(tmp_path / f"mu{mu}", "last")
        with torch.no_grad():
            H = model.delan.mass_matrix(batch.q, model.encode(batch.history)).double().numpy()
        along[mu] = np.mean(np.einsum("bi,bij,bj->b", n, H, n) / h)
    assert along[1.0] < 0.8 * along[0.0], along
    assert runs[1.0].best_val_loss < 2.0 * runs[0.0].best_val_loss
    with pytest.raises(ConfigError, match="self_motion_penalty"):
        _cfg(self_motion_penalty=-1.0)


# --------------------------------------------------------------------------- objective


def _objective_inputs(B: int = 64) -> tuple[Any, ...]:
    torch.manual_seed(0)
    model = ContextualDeLaN(ModelConfig(hidden=(8, 6), lstm_hidden=4, lstm_layers=1))
    g = torch.Generator().manual_seed(1)
    q, qd, qdd, tau = (torch.randn(B, 7, generator=g) for _ in range(4))
    z = torch.randn(B, 10, generator=g)
    n_dir = torch.nn.functional.normalize(torch.randn(B, 7, generator=g), dim=-1)
    h_n = torch.rand(B, generator=g) + 0.05
    scale, inertia = torch.rand(7, generator=g) + 0.5, torch.rand(7, generator=g) + 0.1
    return model.delan, q, qd, qdd, z, tau, scale, inertia, 1e-3, n_dir, h_n, 1.0


def test_objective_is_the_fit_plus_both_priors() -> None:
    delan, q, qd, qdd, z, tau, scale, inertia, lam, n_dir, h_n, mu = _objective_inputs()
    H = delan.mass_matrix(q, z)
    fit = (((delan(q, qd, qdd, z) - tau) / scale) ** 2).mean()
    prior_diag = ((torch.diagonal(H, dim1=1, dim2=2) / inertia) ** 2).sum(-1).mean()
    along = torch.einsum("bi,bij,bj->b", n_dir, H, n_dir)
    want = fit + lam * prior_diag + mu * ((along / h_n) ** 2).mean()
    got = objective_module.objective(delan, q, qd, qdd, z, tau, scale, inertia, lam, n_dir, h_n, mu)
    torch.testing.assert_close(got, want)
    terms = objective_module.objective_terms(
        delan, q, qd, qdd, z, tau, scale, inertia, lam, n_dir, h_n, mu
    )
    torch.testing.assert_close(
        terms, torch.stack([fit, lam * prior_diag, mu * ((along / h_n) ** 2).mean()])
    )
    bare = objective_module.objective(delan, q, qd, qdd, z, tau, scale, None, 0.0, None, None, 0.0)
    torch.testing.assert_close(bare, fit)


def test_compile_is_on_only_where_it_pays_and_a_failing_compiler_falls_back(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    should = objective_module.should_compile
    cpu = torch.device("cpu")
    assert not should("auto", cpu, objective_module.AUTO_COMPILE_MIN_STEPS - 1)
    assert should("auto", cpu, objective_module.AUTO_COMPILE_MIN_STEPS)
    assert should("on", cpu, 1) and not should("off", cpu, 10**9)
    with pytest.raises(ConfigError, match="compile"):
        resolve_config("smoke", {"compile": "yes"})

    def broken(*args: Any, **kwargs: Any) -> Any:
        def fails(*a: Any) -> torch.Tensor:
            raise RuntimeError("no C++ compiler")

        return fails

    monkeypatch.setattr(torch, "compile", broken)
    args = _objective_inputs()
    obj = objective_module.Objective(compile=True, batch_size=64)
    with pytest.warns(RuntimeWarning, match="eager mode"):
        loss = obj(*args)
    assert not obj.compiled
    torch.testing.assert_close(loss, objective_module.objective(*args))


@pytest.mark.slow
def test_compiled_objective_matches_eager_in_value_and_gradients() -> None:
    args = _objective_inputs()
    delan = args[0]
    obj = objective_module.Objective(compile=True, batch_size=64)
    results = []
    for fn in (obj, objective_module.objective):
        loss = fn(*args)
        grads = torch.autograd.grad(loss, list(delan.parameters()), materialize_grads=True)
        results.append((loss.detach(), grads))
    (l1, g1), (l2, g2) = results
    assert obj.compiled
    torch.testing.assert_close(l1, l2, rtol=1e-5, atol=1e-6)
    for a, b in zip(g1, g2, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * float(b.abs().max()) + 1e-8)


def test_a_run_from_before_the_loss_terms_resumes_with_its_columns(
    dataset: Path, tmp_path: Path
) -> None:
    run = tmp_path / "old"
    train(dataset, run, _cfg(epochs=1))
    # What a run directory written before the per-term losses holds: no train_* columns.
    old = [f"train_{k}" for k in objective_module.LOSS_TERMS]
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    header = [k for k in rows[0] if k not in old]
    with (run / "metrics.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=header, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    train(dataset, run, _cfg(epochs=2), resume=True)
    again = list(csv.DictReader((run / "metrics.csv").open()))
    assert len(again) == 2 and list(again[1]) == header
    assert (run / "loss_curve.png").is_file()  # drawn from the columns there are


# --------------------------------------------------------------------------- context supervision

SUPERVISED_TINY = TINY["model"] | {"nz": 4}


def test_each_row_carries_its_episodes_standardised_payload(dataset: Path) -> None:
    data = load_training_data(dataset, nq=7, n_history=5, payload_context=True)
    assert load_training_data(dataset, nq=7, n_history=5).train.context_target is None
    raw = {0: (0.0, 0, 0, 0), 1: (1.0, 0, 0, 0.05), 2: (2.0, 0.1, 0, 0.2), 3: (1.5, 0, 0.075, 0.12)}
    # env e's episodes are rows [2e T, 2(e + 1) T) of train (envs 0-2) and all of val (env 3)
    train_raw = np.repeat(np.array([raw[e] for e in (0, 1, 2)]), 2 * T, axis=0)
    # the statistics of the rows the loss sees: those with a full history
    seen = train_raw[data.train.targets.numpy()]
    assert len(seen) < len(train_raw)
    mean, std = seen.mean(0), seen.std(0, ddof=1)
    varies = std > 0
    assert varies.tolist() == [True, True, False, True]  # no training payload has m c_y
    std[~varies] = 1.0
    assert data.train.context_target is not None and data.val.context_target is not None
    np.testing.assert_allclose(
        data.train.context_target.numpy(), (train_raw - mean) / std, rtol=1e-5, atol=1e-5
    )
    # the training split's statistics, not its own; the column the training payloads do not
    # vary is 0 in validation too (env 3's m c_y = 0.075 is not scaled by ~1/0)
    val = (np.array(raw[3]) - mean) / std * varies
    assert val[2] == 0.0 and abs(val[0]) > 0.1
    np.testing.assert_allclose(
        data.val.context_target.numpy(), np.tile(val, (2 * T, 1)), rtol=1e-5, atol=1e-6
    )
    rows = data.train.targets[[0, -1]]
    b = data.train.batch(rows)
    assert b.context_target is not None
    assert torch.equal(b.context_target, data.train.context_target[rows])


def test_context_supervision_refuses_a_dataset_of_one_payload(
    tmp_path: Path, panda_nominal: NominalModel
) -> None:
    attrs = DatasetAttrs(
        robot="panda", dt=0.02, joint_names=panda_nominal.spec.joint_names, config={}, seed=0
    )
    # what a robot's logs hold (no payload recorded), and one payload on every episode
    for name, payload in (("none", Payload()), ("one", Payload(1.5, (0.0, 0.02, 0.1)))):
        b = DatasetBuilder(tmp_path / f"{name}.h5", attrs)
        for env in range(3):
            b.write_env(env, [_episode(panda_nominal, env, 0, payload)])
        path = b.finalize([0, 1], [2])
        assert load_training_data(path, nq=7, n_history=5).train.context_target is None
        with pytest.raises(DatasetError, match="same payload"):
            load_training_data(path, nq=7, n_history=5, payload_context=True)


def test_the_context_supervision_term_is_the_weighted_squared_error_of_the_first_entries() -> None:
    z = torch.randn(16, 6, requires_grad=True)
    target = torch.randn(16, 4)
    term = objective_module.context_supervision_term(z, target, 0.5)
    expected = 0.5 * (z[:, :4] - target).square().sum(-1).mean()
    torch.testing.assert_close(term, expected)
    term.backward()
    assert z.grad is not None and torch.count_nonzero(z.grad[:, 4:]) == 0  # the rest stays free
    for off in (
        objective_module.context_supervision_term(z, None, 1.0),
        objective_module.context_supervision_term(z, target, 0.0),
    ):
        assert float(off) == 0.0


def test_context_supervision_teaches_the_encoder_the_payload(dataset: Path, tmp_path: Path) -> None:
    cfg = _cfg(model=SUPERVISED_TINY, epochs=30, noise={"enabled": False})
    train(dataset, tmp_path / "free", cfg)
    result = train(dataset, tmp_path / "taught", dataclasses.replace(cfg, context_supervision=10.0))
    data = load_training_data(dataset, nq=7, n_history=5, payload_context=True)
    free, taught = (
        context_rmse(load_model(tmp_path / r, "last"), data.train, 4096) for r in ("free", "taught")
    )
    # standardised units: 1 is the training mean's error; a free context is not the payload
    # (an entry of it may correlate with one by chance, so the means are compared)
    assert np.mean(taught) < 0.4 and np.mean(taught) < 0.5 * np.mean(free), (taught, free)
    assert len(result.extra["val_context_rmse"]) == 4
    # the baseline it is read against: a context that always says the training mean
    assert data.val.context_target is not None
    guess = data.val.context_target[data.val.targets].double().square().mean(0).sqrt()
    np.testing.assert_allclose(result.extra["val_context_rmse_mean_guess"], guess, rtol=1e-9)
    assert result.extra["val_context_rmse_mean_guess"][2] == 0.0  # m c_y: no training spread
    # on the training split the mean guess is off by one standard deviation, by construction
    np.testing.assert_allclose(context_mean_guess_rmse(data.train), [1, 1, 0, 1], atol=1e-2)
    header = next(csv.reader((tmp_path / "taught" / "metrics.csv").open()))
    assert "train_context_supervision" in header
    rows = list(csv.DictReader((tmp_path / "taught" / "metrics.csv").open()))
    assert float(rows[-1]["train_context_supervision"]) < float(
        rows[0]["train_context_supervision"]
    )
    free_results = json.loads((tmp_path / "free" / "train_results.json").read_text())
    assert "val_context_rmse" not in free_results
    assert "context_standardisation" not in free_results
    # the run says what its taught entries stand for: applied to each row's raw (m, m c) the
    # recorded standardisation gives the training target (m c_y, not varied, is 0 in both)
    stored = json.loads((tmp_path / "taught" / "train_results.json").read_text())
    standard = PayloadStandardisation.from_json_dict(stored["context_standardisation"])
    assert standard == data.context_standardisation and standard.scale[2] == 0.0
    with open_dataset(dataset) as ds:
        mass, com = ds.episode_payloads("val")
    rows = np.repeat(np.c_[mass, mass[:, None] * com], T, axis=0)
    np.testing.assert_allclose(standard.apply(rows), data.val.context_target.numpy(), atol=1e-6)


def test_the_payload_context_diagnosis_puts_the_true_payload_in_the_taught_entries(
    dataset: Path, tmp_path: Path, panda_nominal: NominalModel
) -> None:
    """``-o context=payload``: z_1..z_4 the true payload's standardised point mass, the
    other entries the encoder's, and a run that was not taught is refused."""
    from cadelac.policies import PolicyContext, make_policy

    cfg = _cfg(model=SUPERVISED_TINY | {"nz": 6})  # two entries stay free
    train(dataset, tmp_path / "taught", dataclasses.replace(cfg, context_supervision=1.0))
    train(dataset, tmp_path / "free", cfg)
    stored = json.loads((tmp_path / "taught" / "train_results.json").read_text())
    standard = PayloadStandardisation.from_json_dict(stored["context_standardisation"])
    payload = Payload(2.0, (0.05, 0.0, 0.1))

    def contexts(options: dict[str, Any]) -> np.ndarray:
        ctx = PolicyContext(panda_nominal, 0.02, 12, run_dir=tmp_path / "taught", options=options)
        policy = make_policy("cadelac", ctx)
        q, qd = np.array(panda_nominal.spec.q0), np.zeros(7)
        ref = np.tile(q, (13, 1))
        policy.reset(q, qd)
        policy.set_true_payload(payload)
        # the same measured history for both (the torque applied, not the policy's own), so
        # that the encoder's entries can be compared; past the history's 5 samples the
        # residual MPC is in charge
        tau = panda_nominal.gravity(q)
        for k in range(8):
            policy.act(q, qd, ref, 0 * ref, 0 * ref, None if k == 0 else tau)
        z = policy.context()
        assert z is not None
        return z

    told, encoded = contexts({"context": "payload"}), contexts({})
    np.testing.assert_allclose(told[:4], standard.apply(np.r_[2.0, 2.0 * payload.com_array]))
    assert told.shape == (6,)
    np.testing.assert_array_equal(told[4:], encoded[4:])
    assert not np.allclose(told[:4], encoded[:4])
    for bad in (
        {"mean": [0.0] * 3, "scale": [1.0] * 3},
        {"mean": [math.nan] * 4, "scale": [1.0] * 4},
        [],
    ):
        with pytest.raises(RunDirError, match="context_standardisation"):
            PayloadStandardisation.from_json_dict(bad)
    # eval refuses it before it writes anything
    from cadelac.evaluate import EvalConfig, ScenarioConfig, evaluate

    out = tmp_path / "eval"
    scenario = ScenarioConfig(envs=1, trajs=1, seed=3, duration=1.0)
    untaught = EvalConfig(
        controller="cadelac",
        run_dir=str(tmp_path / "free"),
        options={"context": "payload"},
        scenario_config=scenario,
    )
    with pytest.raises(ConfigError, match="context_supervision > 0"):
        evaluate(untaught, out)
    assert not out.exists()
    with pytest.raises(ConfigError, match="context_supervision > 0"):
        make_policy(
            "cadelac",
            PolicyContext(
                panda_nominal, 0.02, 12, run_dir=tmp_path / "free", options={"context": "payload"}
            ),
        )


def test_context_supervision_off_is_the_paper_loss_and_bad_settings_are_refused(
    dataset: Path, tmp_path: Path
) -> None:
    train(dataset, tmp_path / "paper", _cfg(model=SUPERVISED_TINY))
    train(dataset, tmp_path / "taught", _cfg(model=SUPERVISED_TINY, context_supervision=1.0))
    assert not _same(_weights(tmp_path / "paper"), _weights(tmp_path / "taught"))  # it acts
    # off, the logged loss is the paper's terms alone: the supervision term is 0 every epoch
    rows = list(csv.DictReader((tmp_path / "paper" / "metrics.csv").open()))
    for r in rows:
        assert float(r["train_context_supervision"]) == 0.0
        assert float(r["train_loss"]) == pytest.approx(_paper_terms(r), rel=1e-6)
    taught = list(csv.DictReader((tmp_path / "taught" / "metrics.csv").open()))
    assert all(float(r["train_context_supervision"]) > 0.0 for r in taught)
    with pytest.raises(ConfigError, match="context_supervision"):
        _cfg(model=SUPERVISED_TINY, context_supervision=-1.0)
    with pytest.raises(ConfigError, match="nz >= 4"):
        _cfg(context_supervision=1.0)  # TINY's nz = 2
    with pytest.raises(ConfigError, match="context_supervision"):
        _cfg(model=SUPERVISED_TINY, context_supervision=float("nan"))


def test_context_supervision_epochs_teaches_the_payload_first_then_trains_the_paper_loss(
    dataset: Path, tmp_path: Path
) -> None:
    cfg = _cfg(model=SUPERVISED_TINY, epochs=3, context_supervision=1.0)
    train(dataset, tmp_path / "always", cfg)
    train(dataset, tmp_path / "first", dataclasses.replace(cfg, context_supervision_epochs=1))
    always, first = (
        list(csv.DictReader((tmp_path / r / "metrics.csv").open())) for r in ("always", "first")
    )
    # the same first epoch, then the supervision term is gone from the loss
    assert float(first[0]["train_loss"]) == pytest.approx(float(always[0]["train_loss"]))
    assert float(first[0]["train_context_supervision"]) > 0.0
    for r in first[1:]:
        assert float(r["train_context_supervision"]) == 0.0
        assert float(r["train_loss"]) == pytest.approx(_paper_terms(r), rel=1e-6)
    assert all(float(r["train_context_supervision"]) > 0.0 for r in always)
    with pytest.raises(ConfigError, match="context_supervision > 0"):
        _cfg(model=SUPERVISED_TINY, context_supervision_epochs=10)
    with pytest.raises(ConfigError, match="context_supervision_epochs"):
        _cfg(model=SUPERVISED_TINY, context_supervision=1.0, context_supervision_epochs=-1)


def test_a_curriculum_run_cut_mid_epoch_resumes_exactly(dataset: Path, tmp_path: Path) -> None:
    # cut in epoch 2, the last supervised one: the resumed rest of it is still supervised and
    # epoch 3 is not, as in the uninterrupted run
    cfg = _cfg(model=SUPERVISED_TINY, epochs=3, context_supervision=1.0)
    cfg = dataclasses.replace(cfg, context_supervision_epochs=2)
    train(dataset, tmp_path / "full", cfg)
    with pytest.raises(KeyboardInterrupt, match="resume"):
        train(dataset, tmp_path / "cut", cfg, callbacks=_InterruptAt(1, 1))
    train(dataset, tmp_path / "cut", cfg, resume=True)
    assert _same(_weights(tmp_path / "full"), _weights(tmp_path / "cut"))
    _assert_same_metrics(tmp_path / "full", tmp_path / "cut")
    rows = list(csv.DictReader((tmp_path / "cut" / "metrics.csv").open()))
    supervised = [float(r["train_context_supervision"]) > 0.0 for r in rows]
    assert supervised == [True, True, False]


def test_a_checkpoint_from_before_context_supervision_resumes_exactly(
    dataset: Path, tmp_path: Path
) -> None:
    train(dataset, tmp_path / "full", _cfg())
    with pytest.raises(KeyboardInterrupt, match="resume"):
        train(dataset, tmp_path / "cut", _cfg(), callbacks=_InterruptAt(1, 1))
    path = tmp_path / "cut" / "checkpoints" / "last.pt"
    state = torch.load(path, weights_only=True)
    state["partial_terms"] = state["partial_terms"][:3]  # one term per objective term then
    torch.save(state, path)
    train(dataset, tmp_path / "cut", _cfg(), resume=True)
    assert _same(_weights(tmp_path / "full"), _weights(tmp_path / "cut"))
    # the interrupted epoch's logged terms are the uninterrupted run's: the old partial sums
    # are read into the paper's terms and the new one starts at 0
    _assert_same_metrics(tmp_path / "full", tmp_path / "cut")


# --------------------------------------------------------------------------- encoder_from


def _encoder(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v for k, v in state.items() if k.startswith("encoder.")}


def _delan(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v for k, v in state.items() if k.startswith("delan.")}


@pytest.fixture(scope="module")
def taught_source(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run whose encoder was taught the payload: the first stage of a two-stage schedule."""
    run = tmp_path_factory.mktemp("source") / "taught"
    cfg = _cfg(model=SUPERVISED_TINY, epochs=3, context_supervision=10.0)
    train(dataset, run, cfg)
    return run


def test_a_frozen_encoder_is_its_sources_and_only_the_delan_trains(
    dataset: Path, taught_source: Path, tmp_path: Path
) -> None:
    cfg = _cfg(model=SUPERVISED_TINY, epochs=3, encoder_from=str(taught_source))
    result = train(dataset, tmp_path / "stage2", dataclasses.replace(cfg, freeze_encoder=True))
    source = _weights(taught_source, "best")
    for which in ("last", "best"):
        stage2 = _weights(tmp_path / "stage2", which)
        # the encoder, its input normalisation included, is the source's best, bit for bit
        assert _same(_encoder(stage2), _encoder(source))
        assert not _same(_delan(stage2), _delan(source))  # a fresh DeLaN, trained
    rows = list(csv.DictReader((tmp_path / "stage2" / "metrics.csv").open()))
    assert float(rows[-1]["train_fit"]) < float(rows[0]["train_fit"])
    # the taught entries keep their meaning: the source's standardisation travels with them
    assert PayloadStandardisation.from_run(tmp_path / "stage2") == PayloadStandardisation.from_run(
        taught_source
    )
    assert "val_context_rmse" not in result.extra  # this run taught nothing
    meta = json.loads((tmp_path / "stage2" / "meta.json").read_text())
    assert meta["extra"]["encoder_from"]["run"] == str(taught_source.resolve())
    # without freezing, the source is a warm start: the encoder trains on from it
    warm = train(dataset, tmp_path / "warm", cfg)
    assert warm.best_epoch >= 1
    assert not _same(_encoder(_weights(tmp_path / "warm")), _encoder(source))
    tiny_step = dataclasses.replace(cfg, epochs=1, lr=1e-9)
    train(dataset, tmp_path / "warm_tiny", tiny_step)
    fresh_tiny = dataclasses.replace(tiny_step, encoder_from="")
    train(dataset, tmp_path / "fresh_tiny", fresh_tiny)
    for name, near in (("warm_tiny", True), ("fresh_tiny", False)):
        enc = _encoder(_weights(tmp_path / name))
        gap = max(float((enc[k] - source[k]).abs().max()) for k in enc)
        assert (gap < 1e-5) == near, (name, gap)


def test_a_frozen_encoder_run_resumes_exactly(
    dataset: Path, taught_source: Path, tmp_path: Path
) -> None:
    cfg = _cfg(
        model=SUPERVISED_TINY, epochs=2, encoder_from=str(taught_source), freeze_encoder=True
    )
    train(dataset, tmp_path / "full", cfg)
    train(dataset, tmp_path / "part", dataclasses.replace(cfg, epochs=1))
    train(dataset, tmp_path / "part", cfg, resume=True)
    assert _same(_weights(tmp_path / "full"), _weights(tmp_path / "part"))
    _assert_same_metrics(tmp_path / "full", tmp_path / "part")


def test_encoder_from_refuses_what_does_not_fit(
    dataset: Path, taught_source: Path, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match="encoder_from"):
        _cfg(freeze_encoder=True)
    with pytest.raises(ConfigError, match="freeze_encoder"):
        _cfg(
            model=SUPERVISED_TINY,
            encoder_from=str(taught_source),
            freeze_encoder=True,
            context_supervision=1.0,
        )
    other = dict(SUPERVISED_TINY, lstm_hidden=6)
    with pytest.raises(ConfigError, match="lstm_hidden"):
        train(dataset, tmp_path / "sizes", _cfg(model=other, encoder_from=str(taught_source)))
    assert not (tmp_path / "sizes").exists()  # refused before the run directory is made
    with pytest.raises(RunDirError):
        train(dataset, tmp_path / "none", _cfg(model=SUPERVISED_TINY, encoder_from=str(tmp_path)))
    assert not (tmp_path / "none").exists()


def test_a_detached_context_is_trained_by_the_supervision_alone(
    dataset: Path, tmp_path: Path
) -> None:
    """With ``detach_context`` nothing of the fit reaches the encoder: a term that acts on the
    DeLaN only (the inertia prior) leaves the encoder bit for bit as it was, and changes it
    without the detach."""
    base = _cfg(model=SUPERVISED_TINY, epochs=2, context_supervision=1.0)
    for detach in (True, False):
        cfg = dataclasses.replace(base, detach_context=detach)
        for prior in (0.0, 1.0):
            train(
                dataset,
                tmp_path / f"{detach}_{prior}",
                dataclasses.replace(cfg, inertia_penalty=prior),
            )
        a, b = (_weights(tmp_path / f"{detach}_{p}") for p in (0.0, 1.0))
        assert _same(_encoder(a), _encoder(b)) == detach
        assert not _same(_delan(a), _delan(b))
    # and the supervision alone teaches it the payload (as the joint term does in
    # test_context_supervision_teaches_the_encoder_the_payload)
    cfg = _cfg(model=SUPERVISED_TINY, epochs=30, noise={"enabled": False})
    cfg = dataclasses.replace(cfg, context_supervision=10.0, detach_context=True)
    train(dataset, tmp_path / "pure", cfg)
    data = load_training_data(dataset, nq=7, n_history=5, payload_context=True)
    taught = context_rmse(load_model(tmp_path / "pure", "last"), data.train, 4096)
    assert np.mean(taught) < 0.4, taught


def test_detach_context_needs_four_taught_entries() -> None:
    with pytest.raises(ConfigError, match="detach_context"):
        _cfg(model=SUPERVISED_TINY, detach_context=True)
    with pytest.raises(ConfigError, match="detach_context"):
        _cfg(detach_context=True, context_supervision=1.0, model={**SUPERVISED_TINY, "nz": 6})


def test_episode_contexts_are_each_episodes_mean_of_the_encoders(
    dataset: Path, taught_source: Path
) -> None:
    from cadelac.training.loop import episode_contexts

    model = load_model(taught_source, "best")
    ws = load_training_data(dataset, nq=7, n_history=5).train
    out = episode_contexts(model, ws, batch_size=37)  # batches across episodes
    with torch.no_grad():
        z = model.encode(ws.batch(ws.targets).history)
    starts = ws.starts[ws.targets]
    assert torch.unique(starts).numel() == 6  # 3 training payloads x 2 trajectories
    for start in torch.unique(starts):
        sel = starts == start
        rows = ws.targets[sel]
        torch.testing.assert_close(out[rows], z[sel].mean(0).expand(rows.numel(), -1))
    assert float(z.std(0).max()) > 0  # the per-window context does move


def test_a_frozen_episode_context_run_resumes_exactly_and_keeps_the_encoder(
    dataset: Path, taught_source: Path, tmp_path: Path
) -> None:
    cfg = _cfg(
        model=SUPERVISED_TINY,
        epochs=2,
        encoder_from=str(taught_source),
        freeze_encoder=True,
        frozen_context="episode",
    )
    train(dataset, tmp_path / "full", cfg)
    train(dataset, tmp_path / "part", dataclasses.replace(cfg, epochs=1))
    train(dataset, tmp_path / "part", cfg, resume=True)
    assert _same(_weights(tmp_path / "full"), _weights(tmp_path / "part"))
    _assert_same_metrics(tmp_path / "full", tmp_path / "part")
    assert _same(_encoder(_weights(tmp_path / "full")), _encoder(_weights(taught_source, "best")))
    # the episode's mean is another fit than each window's own context
    window = dataclasses.replace(cfg, frozen_context="window")
    train(dataset, tmp_path / "window", window)
    assert not _same(_delan(_weights(tmp_path / "full")), _delan(_weights(tmp_path / "window")))
    with pytest.raises(ConfigError, match="freeze_encoder"):
        _cfg(frozen_context="episode")
    with pytest.raises(ConfigError, match="frozen_context"):
        dataclasses.replace(cfg, frozen_context="trajectory")
