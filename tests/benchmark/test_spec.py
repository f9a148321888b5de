"""The benchmark spec: strict keys, its cells, and the shipped specs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

import cadelac.benchmark.cells as cells_module
from cadelac.benchmark import expand, load_spec, parse_spec
from cadelac.errors import ConfigError, RunDirError
from cadelac.evaluate import EvalConfig
from cadelac.scenarios import ScenarioConfig, default_mode
from cadelac.sim.world import SimConfig

ROOT = Path(__file__).resolve().parents[2]
BASE: dict[str, Any] = {"controllers": ["lqr"], "scenarios": {"chirp": {"envs": 1, "trajs": 1}}}


def spec(**over: Any) -> dict[str, Any]:
    return {**BASE, **over}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (spec(controler=["lqr"]), r"unknown key 'controler' in the spec; valid: description"),
        (
            spec(controllers=[{"controller": "lqr", "opts": {}}]),
            r"unknown key 'opts' in controllers\[0\]",
        ),
        (spec(scenarios={"chirp": {"envz": 3}}), r"unknown key 'envz' in scenarios\.chirp"),
        (spec(scenarios={"chirp": {"seed": 3}}), r"unknown key 'seed' in scenarios\.chirp"),
        (spec(controllers=["pid"]), r"unknown controller 'pid'"),
        (spec(scenarios={"moon": {}}), r"unknown scenario 'moon'"),
        (spec(controllers=["lqr", "lqr"]), r"label\(s\) lqr appear twice"),
        (spec(seeds=[1, 1]), "a seed appears twice"),
        (spec(seeds=[-1]), "not in 0..2"),
        (spec(horizon=0), r"horizon must be in 1\.\.500"),
        (spec(world="moon"), "world must be realistic or ideal"),
        (spec(scenarios={"chirp": {"envs": 0}}), "scenarios.chirp.envs"),
        ({"controllers": ["lqr"]}, "scenarios is missing"),
        ([1, 2], "must hold a mapping"),
    ],
)
def test_bad_specs_are_refused_with_the_key_named(data: Any, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_spec(data)


def test_a_learned_controller_needs_an_existing_run(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs a trained run"):
        expand(parse_spec(spec(controllers=["cadelac"])))
    missing = tmp_path / "nope"
    s = parse_spec(spec(controllers=["cadelac"], runs={"main": str(missing)}))
    with pytest.raises(
        RunDirError, match=f"run 'main': no run directory or checkpoint at {missing}"
    ):
        expand(s)
    with pytest.raises(ConfigError, match="the spec has no run 'other'"):
        expand(s, {"other": str(tmp_path)})


def test_cells_cover_every_combination_with_distinct_keys_and_labels() -> None:
    s = parse_spec(
        spec(
            controllers=["lqr", "nominal", {"label": "nom-abs", "controller": "nominal"}],
            scenarios={"chirp": {"envs": 1, "trajs": 1}, "pick-place": {}},
            settings={"default": {}, "abs": {"torque_cost": "absolute"}},
            seeds=[3, 4],
        )
    )
    cells = expand(s)
    # lqr takes no MPC settings: one cell per scenario and seed; the MPCs one per setting.
    assert len(cells) == 2 * 2 * (1 + 2 + 2)
    assert len({c.key for c in cells}) == len(cells)
    assert {c.label for c in cells} == {
        "lqr",
        "nominal+default",
        "nominal+abs",
        "nom-abs+default",
        "nom-abs+abs",
    }
    abs_cell = next(c for c in cells if c.label == "nominal+abs")
    assert abs_cell.config.options == {"mpc": {"torque_cost": "absolute"}}
    assert {c.config.mode for c in cells if c.scenario.name == "pick-place"} == {"robot"}
    # The key follows the config: the same spec gives the same keys, a changed knob others.
    assert [c.key for c in expand(s)] == [c.key for c in cells]
    other = parse_spec(
        spec(controllers=["lqr"], scenarios={"chirp": {"envs": 1, "trajs": 1, "duration": 1.0}})
    )
    first = parse_spec(spec(controllers=["lqr"], scenarios={"chirp": {"envs": 1, "trajs": 1}}))
    assert expand(other)[0].key != expand(first)[0].key


def test_a_bad_mpc_setting_is_refused_before_any_work() -> None:
    with pytest.raises(ConfigError, match="cell nominal on chirp"):
        expand(parse_spec(spec(controllers=["nominal"], settings={"x": {"no_such": 1}})))


def test_the_paper_spec_runs_the_evaluations_of_bench_realistic(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What bench/bench_realistic.py --envs 30 --trajs 20 built for the README's tables."""
    run = tmp_path / "run"
    run.mkdir()
    # No trained run here: the configs are what is compared, the weights are not read.
    monkeypatch.setattr(cells_module, "model_fingerprint", lambda config: "0" * 64)
    paper = load_spec(ROOT / "bench" / "specs" / "paper.yaml")
    cells = expand(paper, {"main": str(run)})
    got = [c.config for c in cells]
    assert [c.label for c in cells] == [c.controller for c in got]
    want = [
        EvalConfig(
            controller=controller,
            scenario=scenario,
            run_dir=str(run) if controller == "cadelac" else None,
            mode=default_mode(scenario),
            scenario_config=ScenarioConfig(envs=30, trajs=20, seed=7),
            sim=SimConfig(world="realistic"),
            options={},
        )
        for scenario in ("chirp", "lemniscate", "pick-place")
        for controller in ("nominal", "ekf-paper", "ekf", "rls", "oracle", "cadelac")
    ]
    assert [g.to_dict() for g in got] == [w.to_dict() for w in want]
    assert paper.settings == {"default": {}}


def test_the_shipped_specs_load() -> None:
    for path in sorted((ROOT / "bench" / "specs").glob("*.yaml")):
        assert load_spec(path).controllers, path


def test_the_paper_literal_spec_evaluates_in_the_paper_literal_configs_mpc_form() -> None:
    """bench/specs/paper-literal.yaml's one MPC setting is the `eval` section of the shipped
    `--config paper-literal`, so the benchmark and `cadelac eval --config paper-literal`
    run the same MPC."""
    spec = load_spec(ROOT / "bench" / "specs" / "paper-literal.yaml")
    shipped = yaml.safe_load((ROOT / "cadelac" / "configs" / "paper-literal.yaml").read_text())
    assert spec.settings == {"paper": shipped["eval"]["mpc"]}
    assert {c.controller for c in spec.controllers} >= {"nominal", "ekf-paper", "oracle", "cadelac"}
