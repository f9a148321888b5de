"""The typed configuration layer: every user-settable number is checked before work starts."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cadelac.collect.config import CollectConfig
from cadelac.config import bounded, check_fields, from_mapping, load_yaml, parse_sets, to_plain
from cadelac.control.settings import EKFSettings, MPCSettings
from cadelac.errors import ConfigError
from cadelac.scenarios import ScenarioConfig
from cadelac.sim.world import SimConfig
from cadelac.training.config import TrainConfig, resolve_config
from cadelac_cli.main import app


@dataclass(frozen=True)
class Inner:
    gain: float = bounded(1.0, gt=0.0, le=10.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Outer:
    n: int = bounded(3, ge=1, le=10)
    x: float = 0.5
    flag: bool = True
    name: str = "a"
    weights: tuple[float, ...] = bounded((1.0, 2.0), ge=0.0)
    pair: tuple[float, float] = (0.0, 1.0)
    maybe: float | None = None
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        check_fields(self)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"x": float("nan")}, "x must be a finite number, got NaN"),
        ({"x": "nan"}, "x must be a finite number, got NaN"),
        ({"x": float("inf")}, "x must be a finite number, got inf"),
        ({"x": -math.inf}, "x must be a finite number, got -inf"),
        ({"x": "fast"}, "x must be a finite number, got the text 'fast'"),
        ({"x": True}, "x must be a finite number, got the boolean True"),
        ({"n": 1.5}, "n must be an integer, got 1.5"),
        ({"n": 0}, "n must be >= 1 and <= 10, got 0"),
        ({"n": 11}, "n must be >= 1 and <= 10, got 11"),
        ({"n": False}, "n must be an integer, got the boolean False"),
        ({"flag": "no"}, "flag must be true or false, got 'no'"),
        ({"flag": 1}, "flag must be true or false, got 1"),
        ({"name": 3}, "name must be text"),
        ({"weights": [1.0, -1.0]}, "weights[1] must be >= 0, got -1"),
        ({"weights": [1.0, "a"]}, "weights[1] must be a finite number, got the text 'a'"),
        ({"weights": "1,2"}, "weights must be a list"),
        ({"pair": [1.0]}, "pair must have 2 entries, got 1"),
        ({"maybe": math.nan}, "maybe must be a finite number, got NaN"),
        ({"inner": {"gain": 0.0}}, "top.inner.gain must be > 0 and <= 10, got 0"),
        ({"inner": {"gain": 1.0, "g": 2}}, "unknown key 'g' in top.inner; valid: gain"),
        ({"inner": 5}, "top.inner must be a mapping of Inner keys"),
        ({"m": 1, "k": 2}, "unknown keys 'm', 'k' in top; valid: n, x, flag"),
    ],
)
def test_from_mapping_refuses_by_name(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(Outer, data, "top")
    assert message in str(info.value)


def test_from_mapping_normalises_what_it_accepts() -> None:
    cfg = from_mapping(
        Outer,
        {"n": 4.0, "x": "5e-4", "weights": [1, 2, 3], "maybe": None, "inner": {"gain": "2"}},
        "top",
    )
    assert cfg.n == 4 and isinstance(cfg.n, int)
    assert cfg.x == 5e-4  # YAML 1.1 reads 5e-4 as text
    assert cfg.weights == (1.0, 2.0, 3.0) and all(isinstance(w, float) for w in cfg.weights)
    assert cfg.inner == Inner(2.0)
    assert to_plain(cfg)["weights"] == [1.0, 2.0, 3.0]


def test_direct_construction_is_checked_too() -> None:
    # Defence in depth: code that builds a config without the converter gets the same checks.
    with pytest.raises(ConfigError, match="x must be a finite number, got NaN"):
        Outer(x=float("nan"))
    with pytest.raises(ConfigError, match="gain must be > 0"):
        Inner(gain=-1.0)
    assert Outer(n=np.int64(5)).n == 5
    assert type(Outer(x=np.float32(0.25)).x) is float


def test_big_integers_stay_exact() -> None:
    seed = 2**61 + 1
    assert CollectConfig(seed=seed).seed == seed


def test_parse_sets_builds_nested_mappings() -> None:
    got = parse_sets(["sim.physics_dt=0.002", "envs=3", "excitation.coeff_range=[1, 2]"])
    assert got == {"sim": {"physics_dt": 0.002}, "envs": 3, "excitation": {"coeff_range": [1, 2]}}
    for bad in ("envs", "=3", "a..b=1", "x=[1,"):
        with pytest.raises(ConfigError):
            parse_sets([bad])


# Every shipped config class, with a non-finite value in a float field, is refused at
# construction: NaN passes every `x < lo` test, so it must be caught by name.
FINITE_CASES = [
    (SimConfig, "physics_dt"),
    (SimConfig, "q_noise_std"),
    (CollectConfig, "duration"),
    (CollectConfig, "val_fraction"),
    (ScenarioConfig, "duration"),
    (MPCSettings, "residual_inertia_scale"),
    (MPCSettings, "qp_tol"),
    (EKFSettings, "q_force"),
    (TrainConfig, "lr"),
    (TrainConfig, "inertia_penalty"),
]


@pytest.mark.parametrize(("cls", "name"), FINITE_CASES)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_every_config_refuses_non_finite_numbers(cls: type, name: str, bad: float) -> None:
    with pytest.raises(ConfigError, match=f"{name} must be a finite number"):
        cls(**{name: bad})


def test_defaults_of_every_config_are_valid() -> None:
    for cls in (SimConfig, CollectConfig, ScenarioConfig, MPCSettings, EKFSettings, TrainConfig):
        obj = cls()
        assert dataclasses.replace(obj) == obj  # a round trip through the checks


def test_resolve_config_tuples_from_yaml_lists() -> None:
    cfg = resolve_config("smoke", {"noise": {"var_qd": [0.0] * 7}, "model": {"hidden": [8]}})
    assert cfg.noise.var_qd == (0.0,) * 7 and cfg.model.hidden == (8,)


@pytest.mark.parametrize(
    ("yaml_text", "flags", "message"),
    [
        ("lr: fast\n", [], "train.lr must be a finite number, got the text 'fast'"),
        ("batch_size: 1.5\n", [], "train.batch_size must be an integer, got 1.5"),
        ("seed: -1\n", [], "train.seed must be >= 0, got -1"),
        ("lr: .nan\n", [], "train.lr must be a finite number, got NaN"),
        ("model: {eps: .inf}\n", [], "train.model.eps must be a finite number, got inf"),
        ("model: {hidden: [0]}\n", [], "train.model.hidden[0] must be >= 1"),
        ("noise: {var_qd: 1}\n", [], "train.noise.var_qd must be a list"),
        ("epoch: 3\n", [], "unknown key 'epoch' in train; valid: model, noise, epochs"),
        ("", ["--epochs", "1000000000000"], "train.epochs must be >= 1 and <= 1000000"),
        ("", ["--epochs", "0"], "train.epochs must be >= 1"),
        ("", ["--preset", "fast"], "unknown preset 'fast'"),
        ("", ["--run", "/proc/cadelac-run"], "--run /proc/cadelac-run: cannot create it in /proc"),
    ],
)
def test_train_cli_refuses_bad_settings_before_work(
    tmp_path: Path, yaml_text: str, flags: list[str], message: str
) -> None:
    cfg = tmp_path / "train.yaml"
    cfg.write_text(yaml_text)
    run = tmp_path / "run"
    args = ["train", "--data", str(tmp_path / "none.h5"), "--config", str(cfg), "--no-progress"]
    if "--run" not in flags:
        args += ["--run", str(run)]
    result = CliRunner().invoke(app, [*args, *flags])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert not run.exists()


def test_version_flag() -> None:
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("cadelac ")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["collect", "--set", "sim.q_noise_std=nan"], "sim.q_noise_std must be a finite number"),
        (["collect", "--set", "envs"], "--set expects KEY=VALUE"),
        (["collect", "--set", "sim.dt=0.1"], "unknown key 'dt' in collect.sim"),
        (["collect", "--workers", "0"], "--workers must be >= 1"),
        (["train", "--data", "d.h5", "--set", "model.eps=-1"], "train.model.eps must be > 0"),
        (["train", "--data", "d.h5", "--set", "lr=[1"], "--set lr: cannot read the value"),
        (
            ["train", "--data", "d.h5", "--set", "model.friction=stribeck"],
            "model.friction must be one of ('none', 'viscous_coulomb')",
        ),
        (
            ["train", "--data", "d.h5", "--set", "model.friction_velocity=0"],
            "train.model.friction_velocity must be > 0",
        ),
        (["demo", "--workers", "-2"], "--workers must be >= 1"),
    ],
)
def test_set_items_are_checked_like_the_config_file(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "out"
    flag = {"collect": "--out", "train": "--run", "demo": "--out"}[args[0]]
    result = CliRunner().invoke(app, [*args, flag, str(out)])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert not out.exists()


def test_malformed_yaml_config_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("envs: [1,\n")
    result = CliRunner().invoke(
        app, ["collect", "--config", str(bad), "--out", str(tmp_path / "d")]
    )
    assert result.exit_code == 2
    assert "is not valid YAML" in result.output and "line 2" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_yaml_reads_plain_scalars_as_yaml_1_2() -> None:
    got = load_yaml("a: no\nb: yes\nc: true\nd: 1e-3\ne: off\nf: False\n")
    assert got == {"a": "no", "b": "yes", "c": True, "d": 1e-3, "e": "off", "f": False}
    with pytest.raises(ConfigError, match="include_unloaded must be true or false, got 'no'"):
        CollectConfig.from_dict(load_yaml("include_unloaded: no\n"))
    # Still a safe loader: tags that build Python objects are refused.
    with pytest.raises(yaml.YAMLError):
        load_yaml("x: !!python/object/apply:os.system ['true']\n")


def test_paper_literal_config_is_the_papers_formulation() -> None:
    from cadelac_cli.collect import build_config
    from cadelac_cli.common import load_yaml_config

    collect = build_config(load_yaml_config(Path("paper-literal"), "collect"), {})
    assert (collect.lqr.velocity_weight, collect.lqr.position_weight) == (100.0, 100.0)
    assert collect.lqr.r_weight == 0.05
    assert collect.torque_dither == ()  # the paper's LQR command, nothing added
    train = resolve_config("paper", load_yaml_config(Path("paper-literal"), "train"))
    assert train.model.eps == 0.1
    assert train.inertia_penalty == 0.0 and train.self_motion_penalty == 0.0
    assert train.epochs == 3000
    mpc = from_mapping(MPCSettings, load_yaml_config(Path("paper-literal"), "eval")["mpc"])
    assert mpc.residual_projection == "none" and mpc.torque_cost == "absolute"
    # Since issue 13 the defaults are the paper's in collect and train; the MPC's torque
    # cost on u - u_ref is the one deviation left, and the only one this config undoes.
    assert collect.lqr == CollectConfig().lqr
    assert train == resolve_config("paper")
    assert MPCSettings().torque_cost == "feedforward"
    assert dataclasses.replace(MPCSettings(), torque_cost="absolute") == mpc


def test_deviations_config_is_the_projects_earlier_defaults() -> None:
    from cadelac_cli.collect import build_config
    from cadelac_cli.common import load_yaml_config

    collect = build_config(load_yaml_config(Path("deviations"), "collect"), {})
    assert collect.lqr.position_weight == 1.0e4 and collect.lqr.velocity_weight == 100.0
    train = resolve_config("quick", load_yaml_config(Path("deviations"), "train"))
    assert train.model.eps == 0.01
    assert (train.inertia_penalty, train.self_motion_penalty) == (1e-3, 1.0)
    assert dataclasses.replace(
        train, model=resolve_config("quick").model, inertia_penalty=0.0, self_motion_penalty=0.0
    ) == resolve_config("quick")
