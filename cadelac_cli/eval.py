"""``cadelac eval``: a controller in closed loop with the simulator on a scenario."""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from cadelac.config import from_mapping, merge, parse_sets, to_plain
from cadelac.errors import ConfigError, RunDirError
from cadelac.evaluate import EvalConfig, evaluate
from cadelac.evaluate.seeds import check_eval_seed
from cadelac.executors import DEFAULT_EXECUTOR
from cadelac.io.paths import check_output_dir
from cadelac.io.rundir import trained_robot
from cadelac.report.gl import probe_backend
from cadelac.report.render import RenderSettings
from cadelac.report.videos import render_episodes
from cadelac.results import EvalResults
from cadelac.scenarios import ScenarioConfig, default_mode
from cadelac.sim.world import SimConfig
from cadelac_cli.common import (
    EXECUTOR_HELP,
    RAY_ADDRESS_HELP,
    SET_HELP,
    WORLD_HELP,
    cli_errors,
    cli_executor,
    config_layers,
    console,
)

MAX_VIDEOS = 1000


def results_table(results: EvalResults) -> Table:
    agg = results.aggregate
    joints = [f"q{i + 1}" for i in range(results.nq)]
    table = Table(
        title=f"{results.controller} on {results.scenario} ({results.mode}), "
        f"{agg.episodes} episodes, {agg.diverged} diverged"
    )
    table.add_column("metric", style="bold")
    for j in joints:
        table.add_column(j, justify="right")
    table.add_row(escape("position RMSE [rad]"), *(f"{v:.4f}" for v in agg.position_rmse))
    table.add_row(escape("velocity RMSE [rad/s]"), *(f"{v:.4f}" for v in agg.velocity_rmse))
    table.add_row(escape("residual-torque RMSE [N·m]"), *(f"{v:.3f}" for v in agg.residual_rmse))
    return table


def timing_table(results: EvalResults) -> Table:
    table = Table(
        title=escape("controller time [ms]") + f" (EE RMSE {results.aggregate.ee_rmse:.4f} m)"
    )
    for c in ("", "p50", "p99", "max", "deadline misses"):
        table.add_column(c, justify="right")
    for key, s in (("total", results.timing.total), ("model", results.timing.model)):
        table.add_row(key, f"{s.p50:.3f}", f"{s.p99:.3f}", f"{s.max:.3f}", str(s.deadline_misses))
    return table


def parse_mpc_options(items: list[str], base: dict[str, Any] | None = None) -> dict[str, Any]:
    """``KEY=VALUE`` strings to MPC settings (values parsed as YAML scalars or lists), checked
    by building :class:`~cadelac.control.settings.MPCSettings` from them.

    Raises:
        ConfigError: on a malformed item, an unknown key or a value the settings reject.
    """
    from cadelac.control.settings import MPCSettings

    known = {f.name for f in dataclasses.fields(MPCSettings)} - {"build", "horizon", "dt"}
    if not isinstance(base, dict | None):
        raise ConfigError(f"the config's 'mpc' must be a mapping, got {type(base).__name__}")
    flags = parse_sets(items, "--mpc")  # the grammar of --set
    for key in [*(base or {}), *flags]:
        if key not in known:
            raise ConfigError(f"unknown MPC setting {key!r}; known: {', '.join(sorted(known))}")
    out = merge(base or {}, {k: tuple(v) if isinstance(v, list) else v for k, v in flags.items()})
    settings = from_mapping(MPCSettings, out, "mpc")  # validates (raises ConfigError)
    # The checked, normalised values (``"0.5"`` -> 0.5), as plain data for the results file.
    return {k: to_plain(getattr(settings, k)) for k in out}


def eval_command(
    controller: Annotated[
        str,
        typer.Option(
            help="nominal, ekf, ekf-paper, rls, cadelac, oracle, lqr (a registered policy)."
        ),
    ],
    run: Annotated[
        Path | None, typer.Option("--run", help="Trained run directory (cadelac).")
    ] = None,
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            help="Arm to simulate: panda or fr3 [default: the arm --run was trained for, "
            "else panda].",
        ),
    ] = None,
    scenario: Annotated[str, typer.Option(help="chirp, lemniscate, pick-place, swing.")] = "chirp",
    envs: Annotated[int, typer.Option(help="Payload environments.")] = 30,
    trajs: Annotated[int, typer.Option(help="Trajectories per environment.")] = 20,
    seed: Annotated[int, typer.Option(help="Evaluation seed (must differ from the data's).")] = 1,
    duration: Annotated[float | None, typer.Option(help="Seconds per episode.")] = None,
    mode: Annotated[
        str | None,
        typer.Option(
            help="direct (MPC torque at 50 Hz) or robot (the 1 kHz PD + feed-forward law) "
            "[default: robot for lemniscate, pick-place, swing; direct for chirp]."
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            help="Parallel processes [default: 1]; with --executor ray, tasks at once "
            "[default: the cluster's CPUs]."
        ),
    ] = None,
    executor: Annotated[str, typer.Option(help=EXECUTOR_HELP)] = DEFAULT_EXECUTOR,
    ray_address: Annotated[str | None, typer.Option("--ray-address", help=RAY_ADDRESS_HELP)] = None,
    out: Annotated[Path | None, typer.Option(help="Output directory.")] = None,
    force: Annotated[bool, typer.Option(help="Overwrite existing results.")] = False,
    mpc: Annotated[
        list[str] | None,
        typer.Option(
            "--mpc",
            help="MPC setting KEY=VALUE (repeatable), e.g. residual_projection=flange.",
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(help="YAML file (or shipped config name) with an 'mpc:' mapping."),
    ] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help=SET_HELP)] = None,
    option: Annotated[
        list[str] | None,
        typer.Option(
            "--option",
            "-o",
            help="Policy option KEY=VALUE (dotted, repeatable), e.g. rls.forgetting=0.99 or "
            "ekf.wrench=false; the MPC's settings go through --mpc.",
        ),
    ] = None,
    world: Annotated[str, typer.Option(help=WORLD_HELP)] = "realistic",
    video: Annotated[
        int,
        typer.Option(
            help="Also render the first N episodes into OUT/videos/ (MP4; 0: none).",
        ),
    ] = 0,
) -> None:
    """Evaluate a controller in closed loop; write eval_results.json, metrics.csv, episodes.h5."""
    with cli_errors():
        layers = config_layers(config, set_, "eval")
        settings = parse_mpc_options(mpc or [], layers.pop("mpc", None))
        # Every other key of the config's eval section, and --option, is a policy option
        # (checked against the policy's OPTIONS when EvalConfig is built).
        policy_options = merge(layers, parse_sets(option or [], "--option"))
        if "mpc" in policy_options:
            raise ConfigError("give MPC settings with --mpc KEY=VALUE, not --option mpc...")
        options = ({"mpc": settings} if settings else {}) | policy_options
        mode = mode or default_mode(scenario)
        if robot is None:
            # The arm the run was trained for, else the Panda (the paper's arm); a directory
            # that is no readable run is reported by the checks that need it, not here.
            found = None
            if run is not None and run.is_dir():
                with contextlib.suppress(RunDirError):
                    found = trained_robot(run)
            robot = found or "panda"
        cfg = EvalConfig(
            controller=controller,
            robot=robot,
            scenario=scenario,
            run_dir=str(run) if run else None,
            mode=mode,
            scenario_config=ScenarioConfig(envs=envs, trajs=trajs, seed=seed, duration=duration),
            sim=from_mapping(SimConfig, {"world": world}, "sim"),
            options=options,
        )
        check_eval_seed(cfg)
        out_dir = check_output_dir(out or Path("runs") / "eval" / f"{controller}_{scenario}_{mode}")
        if workers is None and executor == "process":
            workers = 1  # eval's default: one process (collect's is every core)
        runner = cli_executor(executor, workers, ray_address)
        if not 0 <= video <= MAX_VIDEOS:
            raise ConfigError(f"--video must be >= 0 and <= {MAX_VIDEOS} episodes, got {video}")
        if video:
            probe_backend()  # before the evaluation runs, not after
        progress = Progress(
            TextColumn(f"[bold]eval {controller}/{scenario}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("episodes"),
            TimeElapsedColumn(),
            console=console,
        )
        task = progress.add_task("eval", total=None)

        def on_progress(done: int, total: int) -> None:
            if not progress.live.is_started:
                progress.start()
            progress.update(task, completed=done, total=total)

        # Started before the first episode: an unreachable cluster fails here, alone.
        with runner:
            try:
                result = evaluate(
                    cfg, out_dir, executor=runner, force=force, on_progress=on_progress
                )
            finally:
                progress.stop()
        console.print(results_table(result.results))
        console.print(timing_table(result.results))
        console.print(f"results in [bold]{out_dir}[/]", soft_wrap=True)
        if video:
            render_episodes(
                out_dir,
                video,
                RenderSettings(),
                on_video=lambda v: console.print(f"video: [bold]{v.path}[/]", soft_wrap=True),
            )


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
