"""Dataset schema: round trips, sharded building and resume, validation errors, fingerprints."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from cadelac.errors import ConfigError, DatasetError
from cadelac.io import (
    REQUIRED_ARRAYS,
    SCHEMA_VERSION,
    DatasetAttrs,
    DatasetBuilder,
    EpisodeRecord,
    dataset_fingerprint,
    open_dataset,
    split_envs,
    validate_dataset,
    write_log,
)

NQ = 3
JOINTS = ("j1", "j2", "j3")
CONFIG = {"collect": {"num_envs": 3, "dt": 0.02}, "seed": 7}


def make_attrs(kind: str = "dataset", **overrides: object) -> DatasetAttrs:
    fields: dict[str, object] = {
        "robot": "panda",
        "dt": 0.02,
        "joint_names": JOINTS,
        "config": CONFIG,
        "seed": 7,
        "kind": kind,
    }
    fields.update(overrides)
    return DatasetAttrs(**fields)  # type: ignore[arg-type]


def make_episode(env: int, traj: int, T: int = 6, *, nq: int = NQ, **kw: object) -> EpisodeRecord:
    rng = np.random.default_rng(100 * env + traj)
    arrays = {name: rng.standard_normal((T, nq)) for name in REQUIRED_ARRAYS}
    fields: dict[str, object] = {
        "env_id": env,
        "traj_id": traj,
        "payload_mass": 0.5 * env,
        "payload_com": np.array([0.01, -0.02, 0.03]) * env,
        "seed": 1000 + traj,
        "q0": rng.standard_normal(nq),
        "t": 0.02 * np.arange(T),
        "coeff_a": rng.standard_normal((5, nq)),
        "coeff_b": rng.standard_normal((5, nq)),
        **arrays,
    }
    fields.update(kw)
    return EpisodeRecord(**fields)  # type: ignore[arg-type]


def build(path: Path, envs: dict[int, list[int]], *, val: tuple[int, ...] = ()) -> Path:
    """A finalized dataset with ``envs[env] = [lengths of its trajectories]``."""
    b = DatasetBuilder(path, make_attrs())
    for env, lengths in envs.items():
        b.write_env(env, [make_episode(env, k, T) for k, T in enumerate(lengths)])
    train = [e for e in envs if e not in val]
    return b.finalize(train, list(val))


@pytest.fixture
def small(tmp_path: Path) -> Path:
    return build(tmp_path / "d.h5", {0: [6, 4], 1: [5], 2: [7, 3]}, val=(2,))


# --------------------------------------------------------------------------- records


def test_record_rejects_bad_fields_by_name() -> None:
    with pytest.raises(DatasetError, match="'qd' has shape"):
        make_episode(0, 0, qd=np.zeros((5, NQ)))
    with pytest.raises(DatasetError, match="'t' must be strictly increasing"):
        make_episode(0, 0, t=np.array([0.0, 0.02, 0.02, 0.06, 0.08, 0.1]))
    with pytest.raises(DatasetError, match=r"'tau'.*non-finite"):
        bad = np.zeros((6, NQ))
        bad[2, 1] = np.nan
        make_episode(0, 0, tau=bad)
    with pytest.raises(DatasetError, match="'payload_com'"):
        make_episode(0, 0, payload_com=np.zeros(2))
    with pytest.raises(DatasetError, match="'q0'"):
        make_episode(0, 0, q0=np.zeros(NQ + 1))
    with pytest.raises(DatasetError, match="'coeff_b'"):
        make_episode(0, 0, coeff_b=np.zeros((5, NQ + 1)))
    with pytest.raises(DatasetError, match="extra array 'tau_pred'"):
        make_episode(0, 0, extra_arrays={"tau_pred": np.zeros((4, NQ))})
    with pytest.raises(DatasetError, match="reserved"):
        make_episode(0, 0, extra_arrays={"q": np.zeros((6, NQ))})


def test_attrs_reject_bad_values() -> None:
    with pytest.raises(DatasetError, match="'dt'"):
        make_attrs(dt=0.0)
    with pytest.raises(DatasetError, match="'kind'"):
        make_attrs(kind="weird")
    with pytest.raises(DatasetError, match="JSON"):
        make_attrs(config={"x": object()})


# --------------------------------------------------------------------------- round trip


def test_round_trip(small: Path) -> None:
    original = make_episode(2, 1, 3)
    with open_dataset(small) as ds:
        assert ds.attrs.robot == "panda"
        assert ds.attrs.dt == 0.02
        assert ds.attrs.joint_names == JOINTS
        assert ds.attrs.config == CONFIG
        assert ds.attrs.seed == 7
        assert ds.attrs.schema_version == SCHEMA_VERSION
        assert ds.episode_names == ("e000_t000", "e000_t001", "e001_t000", "e002_t000", "e002_t001")
        assert ds.num_samples == 6 + 4 + 5 + 7 + 3
        np.testing.assert_array_equal(ds.train_envs, [0, 1])
        np.testing.assert_array_equal(ds.val_envs, [2])
        ep = ds.episode("e002_t001")
        assert ep.q.dtype == np.float32 and ep.t.dtype == np.float64
        for name in REQUIRED_ARRAYS:
            np.testing.assert_allclose(ep.array(name), original.array(name), rtol=1e-6)
        np.testing.assert_array_equal(ep.t, original.t)
        assert ep.env_id == 2 and ep.traj_id == 1 and ep.seed == original.seed
        assert ep.payload_mass == original.payload_mass
        np.testing.assert_array_equal(ep.payload_com, original.payload_com)
        np.testing.assert_array_equal(ep.coeff_a, original.coeff_a)
        np.testing.assert_array_equal(ep.q0, original.q0)
        wide = ds.episode("e002_t001", dtype=np.float64)
        assert wide.tau.dtype == np.float64
        assert [e.name for e in ds.episodes("val")] == ["e002_t000", "e002_t001"]
        assert [e.name for e in ds.episodes("train")] == list(ds.episode_names[:3])


def test_load_arrays_offsets_and_windows(small: Path) -> None:
    with open_dataset(small) as ds:
        train = ds.load_arrays(["q", "tau_res", "t"], "train")
        assert train.episode_names == ("e000_t000", "e000_t001", "e001_t000")
        np.testing.assert_array_equal(train.offsets, [0, 6, 10, 15])
        np.testing.assert_array_equal(train.env_ids, [0, 0, 1])
        assert train.arrays["q"].shape == (15, NQ) and train.arrays["q"].dtype == np.float32
        assert train.arrays["t"].dtype == np.float64
        for k, name in enumerate(train.episode_names):
            a, b = train.offsets[k], train.offsets[k + 1]
            np.testing.assert_array_equal(train.arrays["q"][a:b], ds.episode(name).q)
        np.testing.assert_array_equal(train.episode_index, [0] * 6 + [1] * 4 + [2] * 5)
        # Windows of 5 rows: 2 in the first episode, 0 in the 4-sample one, 1 in the third.
        np.testing.assert_array_equal(train.window_starts(5), [0, 1, 10])
        val = ds.load_arrays(["tau"], "val", dtype=np.float64)
        np.testing.assert_array_equal(val.offsets, [0, 7, 10])
        assert val.arrays["tau"].dtype == np.float64
        np.testing.assert_allclose(val.arrays["tau"][7:], make_episode(2, 1, 3).tau, rtol=1e-6)
        everything = ds.load_arrays(["qd"])
        assert everything.num_samples == ds.num_samples
        with pytest.raises(DatasetError, match="no array"):
            ds.load_arrays(["nope"])


def test_split_envs_is_deterministic_and_keeps_env0_in_train() -> None:
    ids = range(101)
    train, val = split_envs(ids, 0.1, seed=3)
    again = split_envs(list(reversed(ids)), 0.1, seed=3)
    np.testing.assert_array_equal(train, again[0])
    np.testing.assert_array_equal(val, again[1])
    assert val.size == 10 and train.size == 91
    assert 0 in train and 0 not in val
    assert set(train) | set(val) == set(ids) and not set(train) & set(val)
    assert not np.array_equal(val, split_envs(ids, 0.1, seed=4)[1])
    # Even with a fraction that would take everything, env 0 and train survive.
    train2, val2 = split_envs([0, 1], 0.9, seed=0)
    assert train2.tolist() == [0] and val2.tolist() == [1]
    with pytest.raises(ConfigError):
        split_envs(ids, 1.0, seed=0)


# --------------------------------------------------------------------------- builder


def test_builder_refuses_existing_file_without_force(small: Path) -> None:
    with pytest.raises(DatasetError, match="--force"):
        DatasetBuilder(small, make_attrs())
    b = DatasetBuilder(small, make_attrs(), force=True)
    b.write_env(5, [make_episode(5, 0)])
    b.finalize([5], [])
    with open_dataset(small) as ds:
        assert ds.episode_names == ("e005_t000",)


def test_interrupted_builder_leaves_no_final_file_and_resumes(tmp_path: Path) -> None:
    final = tmp_path / "d.h5"
    b = DatasetBuilder(final, make_attrs())
    b.write_env(0, [make_episode(0, 0), make_episode(0, 1)])
    b.write_env(1, [make_episode(1, 0)])
    # A crash mid-shard leaves a temporary file behind.
    (b.partial_dir / "env_0002.h5.tmp-12345").write_bytes(b"half a shard")
    del b  # interrupted: no finalize
    assert not final.exists()

    with pytest.raises(DatasetError, match="--resume"):
        DatasetBuilder(final, make_attrs())
    resumed = DatasetBuilder(final, make_attrs(), resume=True)
    assert resumed.completed_envs() == {0, 1}
    with pytest.raises(DatasetError, match="already written"):
        resumed.write_env(1, [make_episode(1, 0)])
    resumed.write_env(2, [make_episode(2, 0)])
    out = resumed.finalize([0, 1], [2])

    assert out == final and not resumed.partial_dir.exists()
    assert not list(tmp_path.glob("*.tmp*"))
    assert validate_dataset(final).kind == "dataset"
    with open_dataset(final) as ds:
        assert ds.episode_names == ("e000_t000", "e000_t001", "e001_t000", "e002_t000")


def test_resume_with_other_config_is_refused(tmp_path: Path) -> None:
    final = tmp_path / "d.h5"
    DatasetBuilder(final, make_attrs()).write_env(0, [make_episode(0, 0)])
    other = {"collect": {"num_envs": 4, "dt": 0.02}, "seed": 7}
    with pytest.raises(DatasetError, match=r"config \(collect\.num_envs\)"):
        DatasetBuilder(final, make_attrs(config=other), resume=True)
    with pytest.raises(DatasetError, match="seed"):
        DatasetBuilder(final, make_attrs(seed=8), resume=True)
    # --force discards the old shards.
    fresh = DatasetBuilder(final, make_attrs(config=other), force=True)
    assert fresh.completed_envs() == set()


def test_builder_checks_episodes_and_split(tmp_path: Path) -> None:
    b = DatasetBuilder(tmp_path / "d.h5", make_attrs())
    with pytest.raises(DatasetError, match="nq = 2"):
        b.write_env(
            0, [make_episode(0, 0, nq=2, coeff_a=np.zeros((5, 2)), coeff_b=np.zeros((5, 2)))]
        )
    with pytest.raises(DatasetError, match="env"):
        b.write_env(0, [make_episode(1, 0)])
    with pytest.raises(DatasetError, match="coeff"):
        b.write_env(0, [make_episode(0, 0, coeff_a=None, coeff_b=None)])
    b.write_env(0, [make_episode(0, 0)])
    b.write_env(1, [make_episode(1, 0)])
    with pytest.raises(DatasetError, match="neither"):
        b.finalize([0], [])
    with pytest.raises(DatasetError, match="both"):
        b.finalize([0, 1], [1])
    assert not (tmp_path / "d.h5").exists()


# --------------------------------------------------------------------------- logs


def test_write_log_round_trip_with_extras(tmp_path: Path) -> None:
    path = tmp_path / "logs" / "eval.h5"
    events = np.array([2.0, 6.5])
    eps = [
        make_episode(
            4,
            k,
            coeff_a=None,
            coeff_b=None,
            extra_arrays={"tau_pred": np.ones((6, NQ)), "ee_pos": np.zeros((6, 3))},
            extra_attrs={"controller": "cadelac", "event_times": events, "rmse": 0.25},
        )
        for k in range(2)
    ]
    write_log(path, make_attrs(kind="eval-log"), eps)
    assert not list(path.parent.glob("*.tmp*"))
    with open_dataset(path) as ds:
        assert ds.attrs.kind == "eval-log" and not ds.has_split
        ep = ds.episode("e004_t001")
        assert ep.coeff_a is None
        np.testing.assert_array_equal(ep.extra_arrays["tau_pred"], np.ones((6, NQ)))
        assert ep.extra_attrs["controller"] == "cadelac"
        assert ep.extra_attrs["rmse"] == 0.25
        np.testing.assert_array_equal(ep.extra_attrs["event_times"], events)
        assert ds.load_arrays(["ee_pos"]).arrays["ee_pos"].shape == (12, 3)
        with pytest.raises(DatasetError, match="no '/split'"):
            _ = ds.train_envs
    with pytest.raises(DatasetError, match="--force"):
        write_log(path, make_attrs(kind="eval-log"), eps)
    with pytest.raises(DatasetError, match="DatasetBuilder"):
        write_log(tmp_path / "x.h5", make_attrs(), eps)
    with pytest.raises(DatasetError, match="same arrays"):
        write_log(
            tmp_path / "y.h5",
            make_attrs(kind="eval-log"),
            [eps[0], make_episode(4, 5, coeff_a=None, coeff_b=None)],
        )


# --------------------------------------------------------------------------- validation


def test_validation_rejects_text_file(tmp_path: Path) -> None:
    p = tmp_path / "notes.h5"
    p.write_text("hello")
    with pytest.raises(DatasetError, match=r"notes\.h5: not an HDF5 file"):
        open_dataset(p)
    with pytest.raises(DatasetError, match="no such"):
        validate_dataset(tmp_path / "missing.h5")


def test_validation_rejects_foreign_hdf5(tmp_path: Path) -> None:
    p = tmp_path / "foreign.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(DatasetError, match="not a cadelac dataset"):
        validate_dataset(p)


def test_validation_rejects_newer_schema(small: Path) -> None:
    with h5py.File(small, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(
        DatasetError, match=f"schema version {SCHEMA_VERSION + 1} is newer than supported"
    ):
        open_dataset(small)


def test_validation_rejects_truncated_file(small: Path) -> None:
    data = small.read_bytes()
    small.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        validate_dataset(small)


def test_validation_rejects_missing_array(small: Path) -> None:
    with h5py.File(small, "a") as f:
        del f["data/qdd_ref"]
    with pytest.raises(DatasetError, match="qdd_ref"):
        validate_dataset(small)


def test_validation_rejects_nq_mismatch(small: Path) -> None:
    with h5py.File(small, "a") as f:
        f.attrs["joint_names"] = ["j1", "j2"]
    with pytest.raises(DatasetError, match="nq = len\\(joint_names\\) = 2"):
        validate_dataset(small)


def test_validation_rejects_missing_attr_and_split(small: Path) -> None:
    with h5py.File(small, "a") as f:
        del f["split"]
    with pytest.raises(DatasetError, match="'/split'"):
        validate_dataset(small)
    with h5py.File(small, "a") as f:
        del f.attrs["dt"]
    with pytest.raises(DatasetError, match="dt"):
        validate_dataset(small)


def test_validation_rejects_split_with_unknown_env(small: Path) -> None:
    with h5py.File(small, "a") as f:
        del f["split/val_envs"]
        f["split/val_envs"] = np.array([9])
    with pytest.raises(DatasetError, match=r"env\(s\) \[9\]"):
        validate_dataset(small)


# --------------------------------------------------------------------------- fingerprint


def test_fingerprint_tracks_content_not_creation_time(tmp_path: Path) -> None:
    a = build(tmp_path / "a.h5", {0: [6], 1: [5]})
    b = build(tmp_path / "b.h5", {0: [6], 1: [5]})
    with h5py.File(b, "a") as f:
        f.attrs["created"] = "1999-01-01T00:00:00+00:00"
    fp = dataset_fingerprint(a)
    assert len(fp) == 64 and fp == dataset_fingerprint(b)
    with h5py.File(b, "a") as f:
        f["data/tau"][3, 1] += 1e-3
    assert dataset_fingerprint(b) != fp
    with h5py.File(a, "a") as f:
        cfg = json.loads(f.attrs["config"])
        cfg["seed"] = 8
        f.attrs["config"] = json.dumps(cfg)
    assert dataset_fingerprint(a) != fp
