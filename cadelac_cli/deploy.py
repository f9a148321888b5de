"""``cadelac deploy``: a trained controller on a robot (or the sim) at 1 kHz."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from cadelac.config import from_mapping, merge, parse_sets
from cadelac.deploy import DeployConfig, SafetyConfig, deploy
from cadelac.deploy.runner import fitting_time_scale
from cadelac_cli.common import WORLD_HELP, cli_errors, console, err_console, load_yaml_config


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


def deploy_command(
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot", help="sim (default), pylibfranka://HOST, franky://HOST or panda-py://HOST."
        ),
    ] = None,
    controller: Annotated[
        str | None,
        typer.Option(
            help="cadelac (default), nominal, ekf, ekf-paper, rls, oracle, lqr "
            "(a registered policy)."
        ),
    ] = None,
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
        str | None,
        typer.Option(help="Scenario (lemniscate: default, pick-place, chirp) or a .npz/.csv file."),
    ] = None,
    episode: Annotated[
        int | None, typer.Option(help="Episode of the scenario (lemniscate: 0-2; default 0).")
    ] = None,
    duration: Annotated[
        float | None, typer.Option(help="Seconds of reference to track, in (0, 3600].")
    ] = None,
    time_scale: Annotated[
        float | None,
        typer.Option(
            help="Play the reference this many times slower, in [1, 100]; a reference too fast "
            "for the velocity guard is refused. Default: 1, or the least scale that keeps the "
            "reference's peak at 95 % of the guard (said on the console)."
        ),
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Scenario seed (default 1).")] = None,
    feedforward: Annotated[
        str | None, typer.Option(help="MPC worker: process (default), thread or inline.")
    ] = None,
    torque_rate: Annotated[
        float | None,
        typer.Option(
            help=f"Largest command change per 1 ms cycle [N·m], in (0, 1] "
            f"(default {SafetyConfig.torque_rate:g})."
        ),
    ] = None,
    position_margin: Annotated[
        float | None,
        typer.Option(
            help=f"Stop this far inside the joint limits [rad], in [0, 0.5] "
            f"(default {SafetyConfig.position_margin:g})."
        ),
    ] = None,
    stale_after: Annotated[
        float | None,
        typer.Option(
            help=f"Feed-forward age where the watchdog fades it [s], in [0, 1] "
            f"(default {SafetyConfig.stale_after:g})."
        ),
    ] = None,
    option: Annotated[
        list[str] | None,
        typer.Option(
            "--option",
            "-o",
            help="Policy option KEY=VALUE (YAML value, dotted KEY for nested ones); repeatable.",
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="YAML file of DeployConfig keys (loop.kp, loop.safety.position_margin, ...); "
            "flags override it.",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="KEY=VALUE over --config (e.g. loop.safety.stop_timeout=2); repeatable."
        ),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Connect and read the state; command nothing.")
    ] = False,
    yes: Annotated[
        bool, typer.Option("--yes", "-y", help="Do not ask before commanding a real robot.")
    ] = False,
    out: Annotated[Path | None, typer.Option(help="Output directory.")] = None,
    force: Annotated[bool, typer.Option(help="Overwrite existing results.")] = False,
    world: Annotated[str | None, typer.Option(help=WORLD_HELP)] = None,
    sim_control: Annotated[
        str | None,
        typer.Option(
            help="HOST:PORT of a `cadelac sim-server` control channel (loopback): read the "
            "world's payload from it and change it at the reference's payload events "
            "(pick-place); the robot's model is never told."
        ),
    ] = None,
) -> None:
    """Run the 1 kHz torque loop with the MPC feed-forward at 50 Hz; log it like an eval.

    Settings come from the defaults, then ``--config``, then ``--set``, then the flags; every
    number is checked finite and in range before anything connects. Exit codes: 0 the
    reference was tracked to its end; 1 the deploy ran and stopped early (a guard, the
    watchdog, Ctrl-C, a fault; logs are written) or its logs could not be written; 2 a
    mistake in the inputs, refused before anything connects or moves.
    """
    say = lambda m: err_console.print(f"[dim]{escape(m)}[/]")  # noqa: E731
    with cli_errors():
        data = merge(load_yaml_config(config, "deploy"), parse_sets(set_ or []))
        flags: dict[str, Any] = {
            "robot": robot,
            "controller": controller,
            "run_dir": str(run) if run else None,
            "arm": arm,
            "trained_on": trained_on,
            "reference": reference,
            "episode": episode,
            "duration": duration,
            "time_scale": time_scale,
            "seed": seed,
            "feedforward": feedforward,
            "world": world,
            "sim_control": sim_control,
        }
        over: dict[str, Any] = {k: v for k, v in flags.items() if v is not None}
        if dry_run:
            over["dry_run"] = True
        safety = {
            k: v
            for k, v in (
                ("torque_rate", torque_rate),
                ("position_margin", position_margin),
                ("stale_after", stale_after),
            )
            if v is not None
        }
        if safety:
            over["loop"] = {"safety": safety}
        if option:
            # The grammar of --set (one for every command): a YAML value, a dotted key
            # for a nested option (mpc.r_weight=[...] is mpc={r_weight: [...]}).
            over["options"] = parse_sets(option, "--option")
        data = merge(data, over)
        cfg = from_mapping(DeployConfig, data)
        auto_scale = "time_scale" not in data
        dry_run = cfg.dry_run
        if auto_scale and not dry_run:
            scale, why = fitting_time_scale(cfg)
            if why is not None:
                err_console.print(f"[yellow]{escape(why)}[/]")
                cfg = dataclasses.replace(cfg, time_scale=scale)
        backend = cfg.robot.partition("://")[0]
        name = f"{cfg.controller}_{Path(cfg.reference).stem}_{backend}"
        out_dir = out or Path("runs") / "deploy" / name

        def confirm(question: str) -> bool:
            if yes:
                return True
            return typer.confirm(question, default=False)

        result = deploy(
            cfg,
            None if dry_run else out_dir,
            confirm=confirm,
            force=force,
            on_status=say,
            raise_on_error=False,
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
        t = d["timing"]
        if t.get("mpc"):
            console.print(_timing_table(s))
            console.print(
                f"jitter std {t.get('jitter_ms', {}).get('std', float('nan')):.3f} ms, "
                f"missed cycles {t.get('missed_cycles', 0)}, late cycles "
                f"{t.get('late_cycles', 0)}, clamped {t['clamped_cycles']}, rate-limited "
                f"{t['rate_limited_cycles']}, faded {t['faded_cycles']}"
            )
        if s["episodes"]:
            rmse = s["episodes"][0]["position_rmse"]
            console.print(escape("position RMSE [rad]: ") + " ".join(f"{v:.4f}" for v in rmse))
        for problem in result.write_errors:
            err_console.print(f"[bold red]not written:[/] {escape(problem)}")
        where = "" if result.write_errors else f"; logs in [bold]{escape(str(out_dir))}[/]"
        colour = "green" if d["completed"] else "bold red"
        # The real stop reason, also when an exception ended the loop (after the stop).
        console.print(f"stop: [{colour}]{escape(d['stop_reason'])}[/]{where}")
        if d["error"] and not d["stop_reason"].startswith("error"):
            # The stop itself failed after a guard or the watchdog had stopped the loop.
            err_console.print(f"[bold red]then:[/] {escape(d['error'])}")
        if not d["completed"] or result.write_errors:
            raise typer.Exit(code=1)


def register(app: typer.Typer) -> None:
    app.command("deploy")(deploy_command)
