"""``collect``: dataset content follows the sampling convention, is seeded and resumable.

Tiny collections (1 s trajectories, 1-2 trajectories, 1-3 environments) keep this fast.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import cadelac.collect.runner as runner
from cadelac.collect import CollectConfig, EnvResult, collect, collect_env
from cadelac.collect.runner import env_payload, episode_seed
from cadelac.errors import ConfigError, DatasetError
from cadelac.io import dataset_fingerprint, open_dataset
from cadelac.robot import NominalModel, get_robot
from cadelac.sim import SimConfig

ARRAYS = ("t", "q", "qd", "qdd", "qdd_true", "tau", "tau_nom", "tau_res", "q_ref", "qd_ref")


def small(**kw: object) -> CollectConfig:
    base: dict[str, object] = {"envs": 2, "trajs": 2, "duration": 1.0, "seed": 3}
    base.update(kw)
    return CollectConfig(**base)  # type: ignore[arg-type]


def read_all(path: Path) -> dict[str, dict[str, np.ndarray]]:
    with open_dataset(path) as ds:
        return {ep.name: {k: ep.array(k) for k in ARRAYS} for ep in ds.episodes(dtype=np.float64)}


def assert_same_data(a: Path, b: Path) -> None:
    da, db = read_all(a), read_all(b)
    assert da.keys() == db.keys()
    for name in da:
        for k in ARRAYS:
            np.testing.assert_array_equal(da[name][k], db[name][k], err_msg=f"{name}/{k}")
    assert dataset_fingerprint(a) == dataset_fingerprint(b)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, CollectConfig]:
    cfg = small()
    out = tmp_path_factory.mktemp("collect") / "small.h5"
    summary = collect(cfg, out, workers=1)
    assert summary.envs == 3 and summary.episodes == 6 and summary.diverged == 0
    assert summary.samples == cfg.total_samples == 3 * 2 * 50
    assert sorted(summary.train_envs + summary.val_envs) == [0, 1, 2]
    return out, cfg


# --- content ---------------------------------------------------------------------------------
def test_file_validates_and_holds_every_episode(small_dataset: tuple[Path, CollectConfig]) -> None:
    path, cfg = small_dataset
    assert not path.with_name(path.name + ".partial").exists()
    with open_dataset(path) as ds:
        assert ds.attrs.robot == "panda" and ds.attrs.dt == cfg.sim.control_dt
        assert list(ds.env_ids) == [0, 1, 2]
        assert len(ds.episode_names) == 6
        assert ds.num_samples == cfg.total_samples
        assert 0 in ds.train_envs


def test_residual_convention_in_file(small_dataset: tuple[Path, CollectConfig]) -> None:
    """tau_res = tau - tau_nom, tau_nom = RNEA(q, qd, qdd), qdd = forward difference of qd.

    The nominal model is the user's: the URDF plus the known rotor inertia in the realistic
    world (the default). The file stores float32, so the checks allow float32 round-off.
    """
    path, cfg = small_dataset
    dt = cfg.sim.control_dt
    assert cfg.sim.world == "realistic"
    panda_nominal = NominalModel.for_world(get_robot(cfg.robot), cfg.sim.world)
    assert panda_nominal.has_armature
    with open_dataset(path) as ds:
        assert ds.attrs.world == "realistic"
        for ep in ds.episodes(dtype=np.float64):
            np.testing.assert_allclose(ep.t, np.arange(ep.num_samples) * dt, atol=1e-12)
            np.testing.assert_allclose(ep.tau_res, ep.tau - ep.tau_nom, atol=1e-4)
            np.testing.assert_allclose(ep.qdd[:-1], np.diff(ep.qd, axis=0) / dt, atol=1e-3)
            tau_nom = panda_nominal.rnea_batch(ep.q, ep.qd, ep.qdd)
            np.testing.assert_allclose(ep.tau_nom, tau_nom, atol=1e-3)


def test_residual_convention_exact_in_memory(panda_nominal: NominalModel) -> None:
    # The ideal world: there the true acceleration is the loaded rigid-body model's exactly.
    cfg = small(envs=1, trajs=1, sim=SimConfig(world="ideal"))
    res = collect_env(cfg, 1)
    ep = res.episodes[0]
    dt = cfg.sim.control_dt
    np.testing.assert_array_equal(ep.tau_res, ep.tau - ep.tau_nom)
    np.testing.assert_allclose(ep.qdd[:-1], np.diff(ep.qd, axis=0) / dt, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        ep.tau_nom, panda_nominal.rnea_batch(ep.q, ep.qd, ep.qdd), rtol=1e-12, atol=1e-12
    )
    # The true acceleration at t_k is the loaded model's forward dynamics under tau_k.
    loaded = panda_nominal.with_payload(env_payload(cfg, 1))
    for k in (0, 10, 49):
        np.testing.assert_allclose(
            ep.qdd_true[k], loaded.aba(ep.q[k], ep.qd[k], ep.tau[k]), rtol=1e-8, atol=1e-8
        )


def test_payloads_per_environment(small_dataset: tuple[Path, CollectConfig]) -> None:
    path, cfg = small_dataset
    with open_dataset(path) as ds:
        by_env = {int(ep.env_id): ep for ep in ds.episodes(dtype=np.float64)}
    unloaded = by_env[0]
    assert unloaded.payload_mass == 0.0
    np.testing.assert_array_equal(unloaded.payload_com, np.zeros(3))
    for env in (1, 2):
        p = env_payload(cfg, env)
        assert 0.0 <= p.mass <= 4.0 and np.all(np.abs(p.com_array) <= 0.3)
        assert by_env[env].payload_mass == pytest.approx(p.mass)
        np.testing.assert_allclose(by_env[env].payload_com, p.com_array)
    # Physics, realistic world: without payload the residual is the joints' friction (Coulomb
    # up to 1.14 N·m plus 0.21 N·m·s/rad damping) and the noise of the finite-difference
    # acceleration through the inertia; a payload of several kg adds to it.
    rms = {e: np.sqrt((by_env[e].tau_res ** 2).mean(axis=0)) for e in by_env}
    friction = np.asarray(get_robot(cfg.robot).joint_dynamics.frictionloss)
    assert np.all(rms[0] > 0.2 * friction) and np.all(rms[0] < 3.0 * friction + 0.5)
    assert min(rms[1].mean(), rms[2].mean()) > rms[0].mean()  # (0.4 and 0.2 kg here)


def test_unloaded_residual_is_only_the_convention_in_the_ideal_world() -> None:
    # Without payload, friction or noise the residual is only the finite-difference
    # convention (≈0.1 N·m); a payload of several kg leaves N·m-sized residuals.
    cfg = small(envs=2, trajs=1, sim=SimConfig(world="ideal"))
    rms = {e: np.sqrt((collect_env(cfg, e).episodes[0].tau_res ** 2).mean()) for e in (0, 1, 2)}
    assert rms[0] < 0.3
    assert min(rms[1], rms[2]) > 5 * rms[0]


def test_torque_dither_is_in_the_applied_torque_and_the_physics(
    panda_nominal: NominalModel,
) -> None:
    """The dither is part of the applied torque: the data keeps its conventions (the true
    acceleration is the loaded model's forward dynamics under the recorded ``tau``), the
    torque differs from the undithered run by about the dither's size, the acceleration
    jumps from step to step, and a zero dither is the paper's data to the bit."""
    ideal = SimConfig(world="ideal")
    dither = (2.0, 2.0, 2.0, 2.0, 0.3, 0.3, 0.3)
    plain = collect_env(small(envs=1, trajs=1, sim=ideal), 1).episodes[0]
    zero = collect_env(small(envs=1, trajs=1, sim=ideal, torque_dither=(0.0,) * 7), 1)
    np.testing.assert_array_equal(zero.episodes[0].tau, plain.tau)
    cfg = small(envs=1, trajs=1, sim=ideal, torque_dither=dither)
    ep = collect_env(cfg, 1).episodes[0]
    loaded = panda_nominal.with_payload(env_payload(cfg, 1))
    for k in (0, 10, 49):
        np.testing.assert_allclose(
            ep.qdd_true[k], loaded.aba(ep.q[k], ep.qd[k], ep.tau[k]), rtol=1e-8, atol=1e-8
        )
    np.testing.assert_allclose(ep.tau_res, ep.tau - ep.tau_nom, atol=1e-12)
    # The LQR reacts to the dither's effect, so tau differs by more than the first kick only
    # after a step; its size per joint is the dither's (within a factor, 50 samples).
    first = np.abs(ep.tau[0] - plain.tau[0])
    assert np.all(first > 0) and np.all(first < 5 * np.asarray(dither))
    # Step-to-step change of the acceleration: white kicks make it several times larger.
    jump = np.abs(np.diff(ep.qdd_true, axis=0)).mean(axis=0)
    jump_plain = np.abs(np.diff(plain.qdd_true, axis=0)).mean(axis=0)
    assert np.all(jump > 3 * jump_plain)
    # Deterministic: the same seed draws the same dither.
    again = collect_env(cfg, 1).episodes[0]
    np.testing.assert_array_equal(again.tau, ep.tau)


def test_episode_seeds_distinct_and_stored(small_dataset: tuple[Path, CollectConfig]) -> None:
    path, cfg = small_dataset
    with open_dataset(path) as ds:
        seeds = {(ep.env_id, ep.traj_id): ep.seed for ep in ds.episodes()}
    assert len(set(seeds.values())) == len(seeds)
    for (env, traj), seed in seeds.items():
        assert seed == episode_seed(cfg, env, traj)


def test_no_unloaded_env(tmp_path: Path) -> None:
    cfg = small(envs=1, trajs=1, include_unloaded=False)
    collect(cfg, tmp_path / "d.h5", workers=1)
    with open_dataset(tmp_path / "d.h5") as ds:
        assert list(ds.env_ids) == [1]


# --- determinism ----------------------------------------------------------------------------
@pytest.mark.parametrize("workers", [1, 2])
def test_same_seed_same_data(
    small_dataset: tuple[Path, CollectConfig], tmp_path: Path, workers: int
) -> None:
    """Per-environment seed streams: the data depends on the seed only, not on the workers."""
    path, cfg = small_dataset
    again = tmp_path / "again.h5"
    collect(cfg, again, workers=workers)
    assert_same_data(path, again)


def test_other_seed_other_data(small_dataset: tuple[Path, CollectConfig], tmp_path: Path) -> None:
    path, _ = small_dataset
    other = tmp_path / "other.h5"
    collect(small(envs=2, trajs=2, seed=4), other, workers=1)
    assert dataset_fingerprint(path) != dataset_fingerprint(other)


# --- resume and overwrite ------------------------------------------------------------------------
def test_resume_completes_without_redoing_finished_envs(
    small_dataset: tuple[Path, CollectConfig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, cfg = small_dataset
    out = tmp_path / "resumed.h5"
    calls: list[int] = []
    real = runner.collect_env

    def crash_after_first(config: CollectConfig, env_id: int) -> EnvResult:
        if calls:
            raise KeyboardInterrupt  # the user pressed Ctrl-C during the second env
        calls.append(env_id)
        return real(config, env_id)

    monkeypatch.setattr(runner, "collect_env", crash_after_first)
    with pytest.raises(KeyboardInterrupt):
        collect(cfg, out, workers=1)
    assert calls == [0]
    assert not out.exists()
    assert (tmp_path / "resumed.h5.partial" / "env_0000.h5").exists()

    # Without --resume or --force the interrupted run is protected.
    monkeypatch.setattr(runner, "collect_env", real)
    with pytest.raises(DatasetError, match="resume"):
        collect(cfg, out, workers=1)

    def spy(config: CollectConfig, env_id: int) -> EnvResult:
        calls.append(env_id)
        return real(config, env_id)

    monkeypatch.setattr(runner, "collect_env", spy)
    calls.clear()
    summary = collect(cfg, out, workers=1, resume=True)
    assert calls == [1, 2]
    assert summary.skipped_envs == 1 and summary.envs == 2
    assert_same_data(path, out)


def test_resume_refuses_changed_config(tmp_path: Path) -> None:
    cfg = small(envs=1, trajs=1)
    out = tmp_path / "d.h5"
    builder = runner.DatasetBuilder(out, runner.dataset_attrs(cfg))
    builder.write_env(0, collect_env(cfg, 0).episodes)  # an interrupted run, by hand
    with pytest.raises(DatasetError, match="different settings"):
        collect(small(envs=1, trajs=1, seed=9), out, workers=1, resume=True)
    summary = collect(cfg, out, workers=1, resume=True)
    assert summary.skipped_envs == 1 and summary.envs == 1


def test_refuses_to_overwrite_without_force(tmp_path: Path) -> None:
    cfg = small(envs=1, trajs=1, include_unloaded=False)
    out = tmp_path / "d.h5"
    collect(cfg, out, workers=1)
    before = dataset_fingerprint(out)
    with pytest.raises(DatasetError, match="already exists"):
        collect(small(envs=1, trajs=1, include_unloaded=False, seed=5), out, workers=1)
    assert dataset_fingerprint(out) == before
    collect(small(envs=1, trajs=1, include_unloaded=False, seed=5), out, workers=1, force=True)
    assert dataset_fingerprint(out) != before


def test_bad_output_and_workers(tmp_path: Path) -> None:
    cfg = small(envs=1, trajs=1)
    with pytest.raises(ConfigError, match="does not exist"):
        collect(cfg, tmp_path / "missing" / "d.h5", workers=1)
    with pytest.raises(ConfigError, match="workers"):
        collect(cfg, tmp_path / "d.h5", workers=0)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mass_range": (-1.0, 2.0)},
        {"mass_range": (3.0, 1.0)},
        {"com_range": (0.3, -0.3)},
        {"duration": 0.0},
        {"duration": 0.02},  # one sample
        {"trajs": 0},
        {"envs": 0, "include_unloaded": False},
        {"robot": "no-such-arm"},
        {"val_fraction": 1.0},
        {"seed": -1},
        {"torque_dither": (1.0, 1.0)},  # not one per joint
        {"torque_dither": (-1.0,) * 7},
        {"torque_dither": (float("nan"),) * 7},
    ],
    ids=str,
)
def test_config_refuses_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        small(**kwargs)


def test_config_from_dict_refuses_unknown_keys() -> None:
    with pytest.raises(ConfigError, match="unknown"):
        CollectConfig.from_dict({"envz": 3})
    with pytest.raises(ConfigError, match="unknown"):
        CollectConfig.from_dict({"sim": {"dt": 0.1}})
    cfg = CollectConfig.from_dict({"mass_range": [0.5, 1.0], "sim": {"q_noise_std": 0.001}})
    assert cfg.mass_range == (0.5, 1.0) and cfg.sim.q_noise_std == 0.001
