"""Every numeric flag of every command refuses non-finite and negative values before work.

The table is built from the command functions' own signatures, so a flag added later is
covered without editing this file.
"""

from __future__ import annotations

import inspect
import typing
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cadelac_cli.benchmark import benchmark_command
from cadelac_cli.collect import collect_command
from cadelac_cli.demo import demo_command
from cadelac_cli.deploy import deploy_command
from cadelac_cli.eval import eval_command
from cadelac_cli.main import app
from cadelac_cli.train import train_command

COMMANDS: dict[str, tuple[Callable[..., None], list[str]]] = {
    # name: (function, base arguments that are valid on their own; {tmp} is the test's dir)
    "collect": (collect_command, ["--out", "{tmp}/d.h5"]),
    "train": (train_command, ["--data", "{tmp}/none.h5", "--run", "{tmp}/run"]),
    "eval": (eval_command, ["--controller", "nominal", "--out", "{tmp}/ev"]),
    "deploy": (deploy_command, ["--robot", "sim", "--controller", "nominal", "--out", "{tmp}/dp"]),
    "demo": (demo_command, ["--out", "{tmp}/demo"]),
    "benchmark": (
        benchmark_command,
        [str(Path(__file__).resolve().parents[2] / "bench/specs/tiny.yaml"), "--out", "{tmp}/b"],
    ),
}


def _numeric_flags(fn: Callable[..., None]) -> list[tuple[str, type]]:
    out = []
    hints = typing.get_type_hints(fn, include_extras=True)
    for name in inspect.signature(fn).parameters:
        tp = hints[name]
        base = typing.get_args(tp)[0] if typing.get_origin(tp) is typing.Annotated else tp
        args = [a for a in typing.get_args(base) if a is not type(None)] or [base]
        if args[0] in (int, float) and len(args) == 1:
            out.append(("--" + name.rstrip("_").replace("_", "-"), args[0]))
    return out


CASES = [
    (cmd, flag, value)
    for cmd, (fn, _) in COMMANDS.items()
    for flag, tp in _numeric_flags(fn)
    for value in (["nan", "inf", "-inf", "-1"] if tp is float else ["-1"])
]


def test_the_table_covers_the_safety_flags() -> None:
    flags = {(c, f) for c, f, _ in CASES}
    for expected in [
        ("deploy", "--position-margin"),
        ("deploy", "--torque-rate"),
        ("deploy", "--stale-after"),
        ("deploy", "--time-scale"),
        ("deploy", "--duration"),
        ("collect", "--duration"),
        ("eval", "--seed"),
        ("train", "--epochs"),
    ]:
        assert expected in flags


@pytest.mark.parametrize(("command", "flag", "value"), CASES)
def test_bad_number_is_one_line_and_exit_2(
    tmp_path: Path, command: str, flag: str, value: str
) -> None:
    base = [a.format(tmp=tmp_path) for a in COMMANDS[command][1]]
    result = CliRunner().invoke(app, [command, *base, flag, value])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    if value in ("nan", "inf", "-inf"):
        assert {"nan": "NaN", "inf": "inf", "-inf": "-inf"}[value] in result.output
    assert list(tmp_path.iterdir()) == [], "nothing may be written for a refused setting"
