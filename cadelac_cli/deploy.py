"""``cadelac deploy``: a trained controller on a robot (or the sim) at 1 kHz."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer
import yaml
from rich.markup import escape
from rich.table import Table

from cadelac.deploy import DeployConfig, LoopConfig, SafetyConfig, deploy
from cadelac.errors import ConfigError
from cadelac_cli.common import cli_errors, console, err_console


def _timing_table(summary: dict) -> Table:
    t = summary["deploy"]["timing"]
    table = Table(title="loop timing")
    for col in ("", "p50", "p99", "max"):
        table.add_column(col, justify="right")
    rows = (
        ("period [ms]", t.get("period_ms", {})),
        ("compute [µs]", t.get("compute_us", {})),
        ("MPC latency [ms]", t["mpc"]["latency_ms"]),
        ("MPC solve [ms]", t["mpc"]["solve_ms"]),
        ("feed-forward age [ms]", t["feedforward_age_ms"]),
    )
    for name, s in rows:
        table.add_row(
            escape(name), *(f"{s.get(k, float('nan')):.3f}" for k in ("p50", "p99", "max"))
        )
    return table


def _options(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--option needs KEY=VALUE, got {item!r}")
        try:
            out[key] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--option {key}: not a YAML value ({exc})") from None
    return out


def deploy_command(
    robot: Annotated[
        str,
        typer.Option("--robot", help="sim, pylibfranka://HOST, franky://HOST or panda-py://HOST."),
    ] = "sim",
    controller: Annotated[
        str, typer.Option(help="nominal, ekf, cadelac, oracle, lqr (a registered policy).")
    ] = "cadelac",
    run: Annotated[
        Path | None, typer.Option("--run", help="Trained run directory (cadelac).")
    ] = None,
    arm: Annotated[
        str | None, typer.Option(help="Arm model: fr3 or panda (default: from the backend).")
    ] = None,
    trained_on: Annotated[
        str | None, typer.Option(help="Arm the run was trained for, if its config lacks it.")
    ] = None,
    reference: Annotated[
        str, typer.Option(help="Scenario (lemniscate, pick-place, chirp) or a .npz/.csv file.")
    ] = "lemniscate",
    episode: Annotated[int, typer.Option(help="Episode of the scenario (lemniscate: 0-2).")] = 0,
    duration: Annotated[float | None, typer.Option(help="Seconds of reference to track.")] = None,
    time_scale: Annotated[
        float, typer.Option(help="Play the reference this many times slower (>= 1).")
    ] = 1.0,
    seed: Annotated[int, typer.Option(help="Scenario seed.")] = 1,
    feedforward: Annotated[
        str | None, typer.Option(help="MPC worker: process (default), thread or inline.")
    ] = None,
    torque_rate: Annotated[
        float, typer.Option(help="Largest command change per 1 ms cycle [N·m].")
    ] = SafetyConfig.torque_rate,
    position_margin: Annotated[
        float, typer.Option(help="Stop this far inside the joint limits [rad].")
    ] = SafetyConfig.position_margin,
    stale_after: Annotated[
        float, typer.Option(help="Feed-forward age where the watchdog fades it [s].")
    ] = SafetyConfig.stale_after,
    option: Annotated[
        list[str] | None,
        typer.Option("--option", "-o", help="Policy option KEY=VALUE (YAML value); repeatable."),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Connect and read the state; command nothing.")
    ] = False,
    yes: Annotated[
        bool, typer.Option("--yes", "-y", help="Do not ask before commanding a real robot.")
    ] = False,
    out: Annotated[Path | None, typer.Option(help="Output directory.")] = None,
    force: Annotated[bool, typer.Option(help="Overwrite existing results.")] = False,
) -> None:
    """Run the 1 kHz torque loop with the MPC feed-forward at 50 Hz; log it like an eval."""
    with cli_errors():
        safety = dataclasses.replace(
            SafetyConfig(),
            torque_rate=torque_rate,
            position_margin=position_margin,
            stale_after=stale_after,
        )
        cfg = DeployConfig(
            robot=robot,
            controller=controller,
            run_dir=str(run) if run else None,
            arm=arm,
            trained_on=trained_on,
            reference=reference,
            episode=episode,
            duration=duration,
            time_scale=time_scale,
            seed=seed,
            feedforward=feedforward,
            dry_run=dry_run,
            loop=LoopConfig(safety=safety),
            options=_options(option or []),
        )
        backend = robot.partition("://")[0]
        out_dir = out or Path("runs") / "deploy" / f"{controller}_{Path(reference).stem}_{backend}"

        def confirm(question: str) -> bool:
            if yes:
                return True
            return typer.confirm(question, default=False)

        result = deploy(
            cfg,
            None if dry_run else out_dir,
            confirm=confirm,
            force=force,
            on_status=lambda m: err_console.print(f"[dim]{escape(m)}[/]"),
        )
        s = result.summary
        if dry_run:
            console.print(f"[bold]{escape(s['robot'])}[/], t = {s['time']:.3f} s")
            console.print(f"q  = {[round(v, 4) for v in s['q']]}")
            console.print(f"qd = {[round(v, 4) for v in s['qd']]}")
            console.print(f"reference: {escape(s['reference_check'])}")
            console.print(f"guard: {escape(s['guard'])}; nothing was commanded")
            return
        d = s["deploy"]
        console.print(_timing_table(s))
        t = d["timing"]
        console.print(
            f"jitter std {t.get('jitter_ms', {}).get('std', float('nan')):.3f} ms, "
            f"missed cycles {t.get('missed_cycles', 0)}, late cycles {t.get('late_cycles', 0)}, "
            f"clamped {t['clamped_cycles']}, rate-limited {t['rate_limited_cycles']}, "
            f"faded {t['faded_cycles']}"
        )
        if s["episodes"]:
            rmse = s["episodes"][0]["position_rmse"]
            console.print(escape("position RMSE [rad]: ") + " ".join(f"{v:.4f}" for v in rmse))
        console.print(f"stop: {escape(d['stop_reason'])}; logs in [bold]{out_dir}[/]")
        if not d["completed"]:
            raise typer.Exit(code=1)


def register(app: typer.Typer) -> None:
    app.command("deploy")(deploy_command)
