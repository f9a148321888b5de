"""``cadelac deploy`` through the CLI (sim backend)."""

from pathlib import Path

from typer.testing import CliRunner

from cadelac_cli.main import app


def test_cli_dry_run() -> None:
    r = CliRunner().invoke(app, ["deploy", "--robot", "sim", "--dry-run", "--controller", "lqr"])
    assert r.exit_code == 0, r.output
    assert "nothing was commanded" in r.output


def test_cli_deploy_sim(tmp_path: Path) -> None:
    args = ["deploy", "--robot", "sim", "--controller", "lqr", "--reference", "pick-place"]
    args += ["--duration", "0.4", "--feedforward", "thread", "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "stop: completed" in r.output and (tmp_path / "o" / "eval_results.json").is_file()


def test_cli_errors_are_one_line() -> None:
    r = CliRunner().invoke(app, ["deploy", "--robot", "libfranka://x", "--dry-run"])
    assert r.exit_code == 2 and "--robot must be" in r.output
    r = CliRunner().invoke(app, ["deploy", "--reference", "lemniscate", "--dry-run"])
    assert r.exit_code == 0  # a dry run does not check the reference's speed against the arm


def test_cli_policy_options() -> None:
    """``--option`` has the grammar of ``--set`` (:func:`cadelac.config.parse_sets`): YAML
    values, and a dotted key is the nested mapping."""
    from cadelac.config import parse_sets

    assert parse_sets(["a=1", "b=[1, 2]", "c=x"], "--option") == {"a": 1, "b": [1, 2], "c": "x"}
    assert parse_sets(["mpc.qp_mode=robust"], "--option") == parse_sets(
        ["mpc={qp_mode: robust}"], "--option"
    )
    r = CliRunner().invoke(app, ["deploy", "--dry-run", "-o", "novalue"])
    assert r.exit_code == 2 and "KEY=VALUE" in r.output
