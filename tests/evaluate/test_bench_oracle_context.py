"""``bench/bench_oracle_context.py``: the residual DeLaN trained with the true payload as z.

The oracle's context must be the payload of the very row it is paired with (a shifted row
would train on another payload's torques and measure nothing), and the script must run end to
end on a real collection and write every joint's share.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import torch

from cadelac.collect import CollectConfig, collect
from cadelac.dynamics.model import ContextualDeLaN
from cadelac.dynamics.runtime import MODEL_KEY
from cadelac.io import open_dataset
from cadelac.io.rundir import RunDir
from cadelac.robot import NominalModel, Payload, get_robot
from cadelac.sim.world import SimConfig
from cadelac.training import load_training_data, train_from_cli
from cadelac.training.data import FIELDS

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "bench_oracle_context.py"


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_oracle_context", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("oracle")
    cfg = CollectConfig(envs=4, trajs=2, duration=1.0, mass_range=(1.2, 2.0), val_fraction=0.25)
    collect(cfg, d / "data.h5", workers=1)
    return d / "data.h5"


def test_payload_rows_follow_the_training_rows(data: Path) -> None:
    rows = _script().payload_rows(str(data), "train")
    with open_dataset(data) as ds:
        arrays = ds.load_arrays(FIELDS, "train")
        episodes = list(ds.episodes("train"))
    assert rows.shape == (arrays.arrays["q"].shape[0], 4)
    for i, ep in enumerate(episodes):
        block = rows[arrays.offsets[i] : arrays.offsets[i + 1]]
        expected = np.r_[ep.payload_mass, ep.payload_mass * np.asarray(ep.payload_com)]
        np.testing.assert_allclose(block, np.broadcast_to(expected, block.shape), rtol=1e-12)
        # the q of the block is the episode's: the rows are aligned, not just counted
        np.testing.assert_array_equal(arrays.arrays["q"][arrays.offsets[i]], ep.q[0])
    assert len({float(m) for m in rows[:, 0]}) == len({ep.env_id for ep in episodes})


@pytest.mark.parametrize(
    "mode",
    [
        [],
        ["--supervised"],
        ["--friction"],
        ["--accel", "true", "--no-noise"],
        ["--accel", "midpoint"],
    ],
)
def test_runs_end_to_end(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: list[str]
) -> None:
    out = tmp_path / "oracle.json"
    argv = [str(SCRIPT), "--data", str(data), "--probe", str(data), "--epochs", "2", *mode]
    monkeypatch.setattr(sys, "argv", [*argv, "--samples", "20", "--json", str(out)])
    _script().main()
    result = json.loads(out.read_text())
    shares = result["oracle"]["share_median"]
    assert len(shares) == 7 and all(s is not None and np.isfinite(s) for s in shares)
    assert result["best_epoch"] in (1, 2) and np.isfinite(result["best_val_fit"])
    assert np.isfinite(result["train_fit"]) and result["train_fit"] > 0
    assert result["joint"] is None
    assert result["supervised"] == ("--supervised" in mode)
    assert result["friction"] == ("viscous_coulomb" if "--friction" in mode else "none")
    assert result["accel"] == (mode[1] if "--accel" in mode else "measured")


def test_true_accel_residual_is_the_payloads_inverse_dynamics(tmp_path: Path) -> None:
    """In the ideal world with exact sensors, ``tau - RNEA_nom(q, qd, qdd_true)`` is the
    payload's own inverse dynamics ``RNEA_loaded - RNEA_nom`` at ``qdd_true``, row by row (the
    simulator's acceleration belongs to the torque held from the sample time), and the
    unloaded arm's rows are zero."""
    cfg = CollectConfig(
        envs=2,
        trajs=1,
        duration=0.5,
        mass_range=(1.5, 2.5),
        val_fraction=0.0,
        sim=SimConfig(world="ideal", q_noise_std=0.0, qd_noise_std=0.0),
    )
    collect(cfg, tmp_path / "ideal.h5", workers=1)
    path = str(tmp_path / "ideal.h5")
    script = _script()
    nominal = NominalModel.for_world(get_robot("panda"), "ideal")
    q, qd, qdd, res = script.accel_rows(path, "train", nominal, "true")
    desc = script.payload_rows(path, "train")
    with open_dataset(path) as ds:
        a = ds.load_arrays(("q", "qd", "qdd_true"), "train", dtype=np.float64).arrays
    np.testing.assert_allclose(qdd.numpy(), a["qdd_true"], rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(q.numpy(), a["q"], rtol=1e-6, atol=1e-6)
    unloaded = desc[:, 0] == 0.0
    assert unloaded.any() and not unloaded.all()
    np.testing.assert_allclose(res.numpy()[unloaded], 0.0, atol=1e-3)
    first = np.flatnonzero(~unloaded)[0]
    k = np.flatnonzero((desc == desc[first]).all(1))  # every row of that payload's episode
    m, c = desc[first, 0], desc[first, 1:] / desc[first, 0]
    loaded = nominal.with_payload(Payload(float(m), (float(c[0]), float(c[1]), float(c[2]))))
    q, qd, acc = a["q"][k], a["qd"][k], a["qdd_true"][k]
    expected = loaded.rnea_batch(q, qd, acc) - nominal.rnea_batch(q, qd, acc)
    assert np.abs(expected).max() > 1.0  # the payload's torque is there to be matched
    np.testing.assert_allclose(res.numpy()[k], expected, atol=1e-3)


def test_midpoint_pairing_is_second_order(tmp_path: Path) -> None:
    """Under the zero-order hold the mean acceleration over a step belongs to the step's mean
    state: in the ideal world, unloaded, with exact sensors, the nominal model leaves several
    times less residual at the midpoint than at the sample's state (``tau_res``)."""
    cfg = CollectConfig(
        envs=0,
        trajs=1,
        duration=2.0,
        val_fraction=0.0,
        sim=SimConfig(world="ideal", q_noise_std=0.0, qd_noise_std=0.0),
    )
    collect(cfg, tmp_path / "ideal.h5", workers=1)
    path = str(tmp_path / "ideal.h5")
    nominal = NominalModel.for_world(get_robot("panda"), "ideal")
    q, _, qdd, res = _script().accel_rows(path, "train", nominal, "midpoint")
    with open_dataset(path) as ds:
        a = ds.load_arrays(("q", "qdd", "tau_res"), "train", dtype=np.float64).arrays
    np.testing.assert_allclose(qdd.numpy(), a["qdd"], rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(q.numpy()[:-1], 0.5 * (a["q"][:-1] + a["q"][1:]), atol=1e-6)
    at_sample = np.sqrt(np.mean(a["tau_res"][:-1] ** 2, axis=0))
    at_mid = np.sqrt(np.mean(res.numpy()[:-1].astype(np.float64) ** 2, axis=0))
    moving = at_sample > 5e-3  # joint 7 carries no gravity or coupling torque here
    assert moving.sum() >= 5
    assert np.all(at_mid[moving] < 0.3 * at_sample[moving]), (at_mid, at_sample)


def test_supervised_target_is_the_payloads_inertia(data: Path) -> None:
    """Row by row, the supervised target is the loaded minus the nominal CRBA (the unloaded
    arm's rows: zero), and a point mass's ΔH is positive semi-definite of rank <= 3."""
    script = _script()
    with open_dataset(data) as ds:
        q = ds.load_arrays(["q"], "train").arrays["q"].astype(np.float64)
        robot, world = ds.attrs.robot, ds.attrs.world
    desc = script.payload_rows(str(data), "train")
    unloaded = desc[:, 0] == 0.0  # the collection's unloaded environment
    assert unloaded.any() and not unloaded.all()
    nominal = NominalModel.for_world(get_robot(robot), world)
    dH = script.rows_delta_h(nominal, q, desc).double().numpy()
    np.testing.assert_array_equal(dH[unloaded], 0.0)
    k = int(np.flatnonzero(~unloaded)[7])
    m, c = desc[k, 0], desc[k, 1:] / desc[k, 0]
    loaded = nominal.with_payload(Payload(float(m), (float(c[0]), float(c[1]), float(c[2]))))
    expected = loaded.mass_matrix(q[k]) - nominal.mass_matrix(q[k])
    np.testing.assert_allclose(dH[k], expected, atol=1e-5)
    eig = np.linalg.eigvalsh(expected)
    assert eig.min() > -1e-9 and np.sum(eig > 1e-6 * eig.max()) <= 3


@pytest.fixture(scope="module")
def taught_run(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-epoch run taught the payload (its encoder is the context ``--z-from`` reads)."""
    run = tmp_path_factory.mktemp("taught") / "run"
    overrides = {"threads": 1, "context_supervision": 1.0, "compile": "off"}
    train_from_cli(data, run, preset="quick", epochs=1, config=overrides)
    return run


def test_encoder_z_is_the_runs_context_of_each_rows_history(data: Path, taught_run: Path) -> None:
    """Row r's context is the frozen encoder on the n_h clean rows before r, and rows without
    a full history stay zero."""
    state = RunDir.open(taught_run).load_checkpoint("best")
    model = ContextualDeLaN.from_payload(state[MODEL_KEY]).eval()
    ws = load_training_data(data, 7, model.config.n_history).train
    z = _script().encoder_z(model, ws, batch=97)  # batches that do not divide the rows
    assert z.shape == (ws.features.shape[0], model.config.nz)
    n_h = model.config.n_history
    with torch.no_grad():
        for r in (int(ws.targets[0]), int(ws.targets[len(ws) // 2]), int(ws.targets[-1])):
            expected = model.encode(ws.features[r - n_h : r].unsqueeze(0))[0]
            torch.testing.assert_close(z[r], expected, rtol=1e-5, atol=1e-6)
    others = torch.ones(ws.features.shape[0], dtype=torch.bool)
    others[ws.targets] = False
    assert others.any() and bool((z[others] == 0).all())
    mean = _script().encoder_z(model, ws, episodes=True)  # one context per episode, its mean
    for start in torch.unique(ws.starts[ws.targets]).tolist():
        rows = ws.targets[ws.starts[ws.targets] == start]
        torch.testing.assert_close(mean[rows], z[rows].mean(0).expand(rows.numel(), -1))
    first = _script().encoder_z(model, ws, entries=4)  # the taught entries only
    torch.testing.assert_close(first[:, :4], z[:, :4])
    assert bool((first[:, 4:] == 0).all()) and bool((z[ws.targets, 4:] != 0).any())


@pytest.mark.parametrize("entries", [[], ["--z-entries", "4", "--z-episode-mean"]])
def test_z_from_runs_end_to_end(
    data: Path,
    taught_run: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    entries: list[str],
) -> None:
    out = tmp_path / "zfrom.json"
    argv = [str(SCRIPT), "--data", str(data), "--probe", str(data), "--epochs", "2", *entries]
    argv += ["--z-from", str(taught_run), "--samples", "20", "--json", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    _script().main()
    result = json.loads(out.read_text())
    for key in ("oracle", "taught", "joint"):  # through the encoder, with the truth, the run's
        shares = result[key]["share_median"]
        assert len(shares) == 7 and all(s is not None and np.isfinite(s) for s in shares)
    assert result["z_from"] == str(taught_run) and result["run"] == str(taught_run)
    assert result["z_entries"] == (4 if entries else None)
    # the fresh DeLaN is not the run's own: its share differs from the jointly trained one
    assert result["oracle"]["share_median"] != result["joint"]["share_median"]


@pytest.mark.parametrize(
    "bad", [["--z-noise", "0.1", "0.1", "0.1", "0.1"], ["--z-entries", "11"], ["--z-entries", "0"]]
)
def test_z_from_refuses_what_does_not_fit(
    data: Path, taught_run: Path, monkeypatch: pytest.MonkeyPatch, bad: list[str]
) -> None:
    argv = [str(SCRIPT), "--data", str(data), "--probe", str(data), "--z-from", str(taught_run)]
    monkeypatch.setattr(sys, "argv", [*argv, *bad])
    with pytest.raises(SystemExit) as err:
        _script().main()
    assert err.value.code == 2
