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

from cadelac.collect import CollectConfig, collect
from cadelac.io import open_dataset
from cadelac.robot import NominalModel, Payload, get_robot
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


@pytest.mark.parametrize("mode", [[], ["--supervised"], ["--friction"]])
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
    assert result["joint"] is None
    assert result["supervised"] == ("--supervised" in mode)
    assert result["friction"] == ("viscous_coulomb" if "--friction" in mode else "none")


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
