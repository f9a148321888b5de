"""Model persistence (weights_only) and the online context encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cadelac.dynamics import ContextEncoderRuntime, ContextualDeLaN, ModelConfig, load_model
from cadelac.errors import ConfigError, RunDirError


def _model() -> ContextualDeLaN:
    torch.manual_seed(0)
    m = ContextualDeLaN(ModelConfig())
    m.fit_normalization(torch.linspace(-1, 1, 21), torch.linspace(0.5, 2, 21), torch.rand(7) + 0.1)
    return m


def test_payload_round_trip_through_a_weights_only_file(tmp_path) -> None:
    m = _model()
    path = tmp_path / "model.pt"
    torch.save({"model": m.to_payload(), "epoch": 3}, path)
    loaded = load_model(path, dtype=torch.float64)
    assert loaded.config == m.config
    for k, v in m.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v.double())
    assert float(loaded.delan.potential_scale) == pytest.approx(float(m.tau_res_scale.max()))


def test_load_model_refuses_foreign_files(tmp_path) -> None:
    with pytest.raises(RunDirError):
        load_model(tmp_path / "missing.pt")
    path = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(ConfigError, match="not a CaDeLaN"):
        load_model(path)
    with pytest.raises(ConfigError, match="unknown key 'layers' in model"):
        ContextualDeLaN.from_payload(_model().to_payload() | {"config": {"nq": 7, "layers": 3}})


def test_runtime_encoder_matches_the_training_encoder() -> None:
    m = _model()
    rt = ContextEncoderRuntime(m)
    rng = np.random.default_rng(0)
    hist = rng.normal(size=(4, 15, 21))
    with torch.no_grad():
        ref = m.encode(torch.from_numpy(hist).float()).double().numpy()
    np.testing.assert_allclose(rt.encode(hist[0]), ref[0], atol=1e-5)
    np.testing.assert_allclose(rt.encode_batch(hist), ref, atol=1e-5)
    assert rt.encode(hist[0]).shape == (10,)
    with pytest.raises(ConfigError, match="shape"):
        rt.encode(hist[0, :14])
    bad = hist[0].copy()
    bad[3, 2] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        rt.encode(bad)


def test_friction_term_persists_and_older_payloads_load(tmp_path) -> None:
    """A model with the friction term saves and loads its gains; a payload written before
    the key existed loads as the paper's residual; a bad setting is refused in one line."""
    torch.manual_seed(1)
    m = ContextualDeLaN(ModelConfig(friction="viscous_coulomb", friction_velocity=0.05))
    assert m.delan.friction_viscous_raw is not None
    with torch.no_grad():
        m.delan.friction_viscous_raw.fill_(-1.45)
    path = tmp_path / "model.pt"
    torch.save({"model": m.to_payload(), "epoch": 1}, path)
    loaded = load_model(path, dtype=torch.float64)
    gains = loaded.delan.friction_gains()
    assert gains is not None and loaded.delan.friction_velocity == 0.05
    torch.testing.assert_close(
        gains[0], torch.full((7,), 0.2107, dtype=torch.float64), atol=1e-4, rtol=0
    )
    old = _model().to_payload()
    for key in ("friction", "friction_velocity"):
        del old["config"][key]
    assert ContextualDeLaN.from_payload(old).delan.friction_gains() is None
    with pytest.raises(ConfigError, match=r"model\.friction must be one of"):
        ModelConfig(friction="stribeck")
    with pytest.raises(ConfigError, match="friction_velocity"):
        ModelConfig(friction_velocity=-0.1)
