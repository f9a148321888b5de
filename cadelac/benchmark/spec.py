"""The benchmark spec: which controllers, scenarios, MPC settings, seeds and trained runs.

A YAML file (read with the safe loader; every key checked, unknown keys refused)::

    world: realistic            # the simulated world of every cell (ideal | realistic)
    horizon: 12                 # MPC horizon N
    seeds: [7]                  # evaluation seeds (each must differ from the data's)
    runs:                       # trained runs, by name (paths relative to the working dir)
      main: runs/paper_realistic
    controllers:                # a registered policy, or a labelled variant of one
      - nominal
      - cadelac
      - label: cadelac-paper-mpc
        controller: cadelac
        options: {mpc: {residual_projection: none, torque_cost: absolute}}
    scenarios:                  # name: ScenarioConfig keys (seed aside) and the mode
      chirp: {envs: 30, trajs: 20}
      lemniscate: {}
      pick-place: {}
    settings:                   # named MPC settings, each an ablation of every MPC cell
      default: {}

Cells are every (controller, scenario, setting, seed), once per run for a controller built
from a trained run (:mod:`cadelac.benchmark.cells`). ``horizon``, ``world``, ``seeds`` and
``settings`` are optional (defaults: 12, realistic, [7], ``{default: {}}``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cadelac.config import coerce, from_mapping, load_yaml, yaml_problem
from cadelac.errors import ConfigError
from cadelac.policies import available_policies
from cadelac.scenarios import ScenarioConfig, available_scenarios, default_mode

TOP_KEYS = (
    "description",
    "world",
    "horizon",
    "seeds",
    "runs",
    "controllers",
    "scenarios",
    "settings",
)
CONTROLLER_KEYS = ("label", "controller", "options")
SCENARIO_EXTRA_KEYS = ("scenario", "mode")
DEFAULT_SEEDS = (7,)
"""The README's evaluation seed (the data's is 0)."""
MAX_SEEDS = 1000
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,63}$")


@dataclass(frozen=True)
class ControllerEntry:
    """A row of the report: ``label`` is the policy ``controller`` with ``options``."""

    label: str
    controller: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ScenarioEntry:
    """A column of the report: scenario ``scenario`` in ``mode``, its knobs in ``config``
    (whose seed each cell replaces by its own)."""

    name: str
    scenario: str
    mode: str
    config: ScenarioConfig


@dataclass(frozen=True)
class BenchmarkSpec:
    controllers: tuple[ControllerEntry, ...]
    scenarios: tuple[ScenarioEntry, ...]
    runs: dict[str, str] = field(default_factory=dict)
    settings: dict[str, dict[str, Any]] = field(default_factory=lambda: {"default": {}})
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    world: str = "realistic"
    horizon: int = 12
    description: str = ""
    source: str = ""  # the file it was read from, for messages


def _where(source: str, key: str) -> str:
    return f"{source}: {key}" if source else key


def _name(value: Any, what: str) -> str:
    if not isinstance(value, str) or not _NAME_RE.match(value):
        raise ConfigError(
            f"{what} must be a name of letters, digits and . _ + - (up to 64), got {value!r}"
        )
    return value


def _mapping(value: Any, what: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"{what} must be a mapping, got {type(value).__name__}")
    return value


def _strict(data: dict[str, Any], known: tuple[str, ...], what: str) -> None:
    unknown = [str(k) for k in data if k not in known]
    if unknown:
        raise ConfigError(
            f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} in "
            f"{what}; valid: {', '.join(known)}"
        )


def _controllers(value: Any, where: str) -> tuple[ControllerEntry, ...]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where} must be a non-empty list of controllers")
    out: list[ControllerEntry] = []
    for k, item in enumerate(value):
        what = f"{where}[{k}]"
        if isinstance(item, str):
            item = {"controller": item}
        if not isinstance(item, dict):
            raise ConfigError(f"{what} must be a controller name or a mapping")
        _strict(item, CONTROLLER_KEYS, what)
        if "controller" not in item:
            raise ConfigError(
                f"{what} needs a 'controller' (one of {', '.join(available_policies())})"
            )
        controller = item["controller"]
        if controller not in available_policies():
            raise ConfigError(
                f"{what}: unknown controller {controller!r}; available: "
                f"{', '.join(available_policies())}"
            )
        label = _name(item.get("label", controller), f"{what}.label")
        out.append(
            ControllerEntry(
                label, controller, dict(_mapping(item.get("options"), f"{what}.options"))
            )
        )
    labels = [c.label for c in out]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise ConfigError(f"{where}: label(s) {', '.join(dup)} appear twice (give each a 'label')")
    return tuple(out)


def _scenarios(value: Any, where: str) -> tuple[ScenarioEntry, ...]:
    if isinstance(value, list):  # a plain list of scenario names
        value = {name: {} for name in value} if all(isinstance(v, str) for v in value) else value
    if not isinstance(value, dict) or not value:
        raise ConfigError(f"{where} must be a non-empty mapping of scenario name to its settings")
    known = (
        tuple(f for f in ScenarioConfig.__dataclass_fields__ if f != "seed") + SCENARIO_EXTRA_KEYS
    )
    out: list[ScenarioEntry] = []
    for name, item in value.items():
        what = f"{where}.{name}"
        _name(name, f"{where} name")
        item = _mapping(item, what)
        _strict(item, known, what)
        scenario = item.get("scenario", name)
        if scenario not in available_scenarios():
            names = ", ".join(available_scenarios())
            raise ConfigError(f"{what}: unknown scenario {scenario!r}; available: {names}")
        mode = item.get("mode", default_mode(scenario))
        if mode not in ("direct", "robot"):
            raise ConfigError(f"{what}.mode must be 'direct' or 'robot', got {mode!r}")
        knobs = {k: v for k, v in item.items() if k not in SCENARIO_EXTRA_KEYS}
        out.append(ScenarioEntry(name, scenario, mode, from_mapping(ScenarioConfig, knobs, what)))
    return tuple(out)


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value or len(value) > MAX_SEEDS:
        raise ConfigError(f"{where} must be a list of 1..{MAX_SEEDS} seeds")
    seeds = tuple(int(coerce(s, int, f"{where}[{k}]")) for k, s in enumerate(value))
    for s in seeds:
        if not 0 <= s < 2**32:
            raise ConfigError(f"{where}: seed {s} is not in 0..2^32-1")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{where}: a seed appears twice")
    return seeds


def parse_spec(data: Any, source: str = "") -> BenchmarkSpec:
    """Check a spec's plain data (as read from YAML) and build it.

    Raises:
        ConfigError: an unknown key anywhere, a missing section, a bad value.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source or 'the spec'} must hold a mapping of keys")
    _strict(data, TOP_KEYS, source or "the spec")
    for key in ("controllers", "scenarios"):
        if key not in data:
            raise ConfigError(f"{_where(source, key)} is missing")
    runs_raw = _mapping(data.get("runs"), _where(source, "runs"))
    runs: dict[str, str] = {}
    for name, path in runs_raw.items():
        _name(name, _where(source, "runs name"))
        if not isinstance(path, str) or not path:
            raise ConfigError(f"{_where(source, 'runs.' + str(name))} must be a path")
        runs[name] = path
    settings_raw = data.get("settings", {"default": {}})
    settings_map = _mapping(settings_raw, _where(source, "settings"))
    if not settings_map:
        raise ConfigError(f"{_where(source, 'settings')} must name at least one setting")
    settings: dict[str, dict[str, Any]] = {}
    for name, mpc in settings_map.items():
        _name(name, _where(source, "settings name"))
        settings[name] = dict(_mapping(mpc, _where(source, f"settings.{name}")))
    world = data.get("world", "realistic")
    if world not in ("realistic", "ideal"):
        raise ConfigError(f"{_where(source, 'world')} must be realistic or ideal, got {world!r}")
    horizon = int(coerce(data.get("horizon", 12), int, _where(source, "horizon")))
    if not 1 <= horizon <= 500:
        raise ConfigError(f"{_where(source, 'horizon')} must be in 1..500, got {horizon}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{_where(source, 'description')} must be text")
    return BenchmarkSpec(
        controllers=_controllers(data["controllers"], _where(source, "controllers")),
        scenarios=_scenarios(data["scenarios"], _where(source, "scenarios")),
        runs=runs,
        settings=settings,
        seeds=_seeds(data.get("seeds", list(DEFAULT_SEEDS)), _where(source, "seeds")),
        world=world,
        horizon=horizon,
        description=description,
        source=source,
    )


def load_spec(path: Path) -> BenchmarkSpec:
    """Read and check the spec file ``path`` (YAML, safe loader).

    Raises:
        ConfigError: a missing or unreadable file, invalid YAML, or a spec error.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"benchmark spec {path} does not exist")
    try:
        data = load_yaml(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"benchmark spec {path} is not valid YAML: {yaml_problem(exc)}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"benchmark spec {path} cannot be read ({exc})") from None
    return parse_spec(data, str(path))
