"""A benchmark's cells: one evaluation each, named by a hash of everything that makes it.

A cell is one (controller, scenario, MPC setting, seed), and one trained run for a
controller built from one. Its key is the SHA-256 of its evaluation config (every field of
:class:`~cadelac.evaluate.EvalConfig`: controller, options with the MPC setting, scenario
knobs, seed, world, horizon, run path), the SHA-256 of the run's checkpoint and its report
label: a finished cell is reused exactly when nothing that could change its results (or
its row) changed, and a changed one gets a new directory, leaving the old one untouched.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any

from cadelac.benchmark.spec import BenchmarkSpec, ControllerEntry, ScenarioEntry
from cadelac.config import merge
from cadelac.errors import ConfigError, RunDirError
from cadelac.evaluate import EvalConfig
from cadelac.evaluate.runner import model_fingerprint
from cadelac.evaluate.seeds import check_eval_seed
from cadelac.policies import policy_class
from cadelac.sim.world import SimConfig

CELL_FORMAT = "cadelac-benchmark-cell"
CELL_VERSION = 1
MAX_LABEL = 64
"""The longest row name a results file holds."""


@dataclass(frozen=True)
class Cell:
    """One evaluation of the benchmark.

    Attributes:
        label: its row in the report: the controller's label, ``+setting`` when the spec
            has several MPC settings, ``.run`` when it has several runs.
        setting: the MPC setting's name (``None`` for a controller without an MPC).
        run: the trained run's name (``None`` for a controller that uses none).
        key: the hash that names its directory (module doc).
    """

    label: str
    controller: ControllerEntry
    scenario: ScenarioEntry
    setting: str | None
    seed: int
    run: str | None
    config: EvalConfig
    model_sha256: str | None
    key: str

    @property
    def dirname(self) -> str:
        return f"{self.scenario.name}/{self.label}_s{self.seed}_{self.key[:12]}"

    def identity(self) -> dict[str, Any]:
        """What the key hashes (and ``cell.json`` records)."""
        return cell_identity(self.label, self.config, self.model_sha256)


def cell_identity(label: str, config: EvalConfig, model_sha256: str | None) -> dict[str, Any]:
    return {
        "format": CELL_FORMAT,
        "version": CELL_VERSION,
        "label": label,
        # Through JSON: tuples and lists hash alike, as they are stored.
        "config": json.loads(json.dumps(config.to_dict())),
        "model_sha256": model_sha256,
    }


def cell_key(identity: dict[str, Any]) -> str:
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def expand(spec: BenchmarkSpec, runs: dict[str, str] | None = None) -> list[Cell]:
    """Every cell of ``spec``, checked (configs, runs, seeds) before any runs.

    Args:
        runs: paths that replace the spec's runs of the same name (``--run NAME=PATH``).

    Raises:
        ConfigError: a bad combination (a learned controller and no run, a seed equal to
            the training data's), an invalid setting or option.
        RunDirError: a run that does not exist or is no trained run.
    """
    run_paths = dict(spec.runs)
    for name, path in (runs or {}).items():
        if name not in run_paths:
            known = ", ".join(run_paths) or "none"
            raise ConfigError(f"--run {name}=...: the spec has no run {name!r} (its runs: {known})")
        run_paths[name] = path
    sim = SimConfig(world=spec.world)  # type: ignore[arg-type]
    several_settings = len(spec.settings) > 1
    several_runs = len(run_paths) > 1
    cells: list[Cell] = []
    fingerprints: dict[str, str | None] = {}
    for scenario in spec.scenarios:
        for ctrl in spec.controllers:
            cls = policy_class(ctrl.controller)
            takes_mpc = "mpc" in cls.OPTIONS
            settings: list[str | None] = list(spec.settings) if takes_mpc else [None]
            if cls.NEEDS_RUN and not run_paths:
                raise ConfigError(
                    f"controller {ctrl.label!r} ({ctrl.controller}) needs a trained run: "
                    "name one under 'runs:' in the spec or with --run NAME=PATH"
                )
            run_names: list[str | None] = list(run_paths) if cls.NEEDS_RUN else [None]
            for setting in settings:
                options = dict(ctrl.options)
                if setting is not None and spec.settings[setting]:
                    options["mpc"] = merge(options.get("mpc") or {}, spec.settings[setting])
                for run in run_names:
                    for seed in spec.seeds:
                        label = ctrl.label
                        # Characters a results file allows in a row name (results.schema).
                        if several_settings and setting is not None:
                            label += f"+{setting}"
                        if several_runs and run is not None:
                            label += f".{run}"
                        if len(label) > MAX_LABEL:
                            raise ConfigError(
                                f"cell label {label!r} is longer than {MAX_LABEL} characters "
                                "(shorten the controller label, setting or run name)"
                            )
                        run_dir = run_paths[run] if run is not None else None
                        where = f"cell {label} on {scenario.name} (seed {seed})"
                        try:
                            config = EvalConfig(
                                controller=ctrl.controller,
                                scenario=scenario.scenario,
                                run_dir=run_dir,
                                mode=scenario.mode,
                                scenario_config=dataclasses.replace(scenario.config, seed=seed),
                                sim=sim,
                                horizon=spec.horizon,
                                options=options,
                            )
                            check_eval_seed(config)
                            if run_dir is not None and run_dir not in fingerprints:
                                fingerprints[run_dir] = model_fingerprint(config)
                        except RunDirError as e:
                            raise RunDirError(f"{where}, run {run!r}: {e}") from None
                        except ConfigError as e:
                            raise ConfigError(f"{where}: {e}") from None
                        digest = fingerprints.get(run_dir) if run_dir is not None else None
                        key = cell_key(cell_identity(label, config, digest))
                        cells.append(
                            Cell(label, ctrl, scenario, setting, seed, run, config, digest, key)
                        )
    return cells
