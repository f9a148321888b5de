"""``cadelac collect``: simulate the LQR on random payloads and write an HDF5 dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from cadelac.collect import CollectConfig, CollectSummary, EnvResult, collect
from cadelac.executors import DEFAULT_EXECUTOR
from cadelac.io.paths import check_output_file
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


def build_config(file_values: dict[str, Any], flags: dict[str, Any]) -> CollectConfig:
    """Defaults < YAML file < command-line flags (flags that were given; ``world`` is the
    ``sim.world`` key)."""
    merged = dict(file_values)
    flags = dict(flags)
    world = flags.pop("world", None)
    merged.update({k: v for k, v in flags.items() if v is not None})
    if world is not None:
        sim = merged.get("sim")
        merged["sim"] = {**sim, "world": world} if isinstance(sim, dict) else {"world": world}
    return CollectConfig.from_dict(merged)


def render_summary(summary: CollectSummary) -> Table:
    table = Table(title=f"dataset {summary.path}", show_header=False)
    table.add_column("what", style="bold")
    table.add_column("value", justify="right")
    table.add_row("environments collected", str(summary.envs))
    if summary.skipped_envs:
        table.add_row("environments resumed (already done)", str(summary.skipped_envs))
    table.add_row("episodes", str(summary.episodes))
    table.add_row("samples (this run)", f"{summary.samples:,}")
    table.add_row("diverged episodes (dropped)", str(summary.diverged))
    if summary.empty_envs:
        table.add_row("environments with no episode left (dropped)", str(summary.empty_envs))
    table.add_row("samples with a clamped torque", f"{100 * summary.saturated_fraction:.1f} %")
    table.add_row(
        "train / val environments", f"{len(summary.train_envs)} / {len(summary.val_envs)}"
    )
    table.add_row("wall time", f"{summary.seconds:.1f} s")
    table.add_row("throughput", f"{summary.samples_per_second:,.0f} samples/s")
    return table


def collect_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset file to write (HDF5).")] = Path(
        "data/panda_dataset.h5"
    ),
    envs: Annotated[
        int | None, typer.Option(help="Random payload environments [default: 100].")
    ] = None,
    trajs: Annotated[
        int | None, typer.Option(help="Trajectories per environment [default: 20].")
    ] = None,
    duration: Annotated[
        float | None, typer.Option(help="Seconds per trajectory [default: 10].")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Master seed [default: 0].")] = None,
    robot: Annotated[str | None, typer.Option(help="Robot name [default: panda].")] = None,
    no_unloaded: Annotated[
        bool, typer.Option("--no-unloaded", help="Do not add the unloaded arm as environment 0.")
    ] = False,
    workers: Annotated[
        int | None,
        typer.Option(
            help="Parallel processes [default: all cores]; with --executor ray, tasks at "
            "once [default: the cluster's CPUs]."
        ),
    ] = None,
    executor: Annotated[str, typer.Option(help=EXECUTOR_HELP)] = DEFAULT_EXECUTOR,
    ray_address: Annotated[str | None, typer.Option("--ray-address", help=RAY_ADDRESS_HELP)] = None,
    config: Annotated[Path | None, typer.Option(help="YAML file with collect config keys.")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help=SET_HELP)] = None,
    resume: Annotated[bool, typer.Option(help="Continue an interrupted collection.")] = False,
    force: Annotated[bool, typer.Option(help="Overwrite an existing dataset.")] = False,
    world: Annotated[str | None, typer.Option(help=WORLD_HELP)] = None,
) -> None:
    """Collect the training dataset (defaults reproduce the paper's 1.01 M samples)."""
    with cli_errors():
        flags: dict[str, Any] = {
            "envs": envs,
            "trajs": trajs,
            "duration": duration,
            "seed": seed,
            "robot": robot,
            "include_unloaded": False if no_unloaded else None,
            "world": world,
        }
        cfg = build_config(config_layers(config, set_, "collect"), flags)
        check_output_file(out)
        runner = cli_executor(executor, workers, ray_address)
        progress = Progress(
            TextColumn("[bold]collect"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("samples"),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
        )
        task = progress.add_task("collect", total=None, rate="")

        def on_start(n_envs: int, n_samples: int) -> None:
            # Started only once every input check has passed, so an error prints alone.
            progress.update(task, total=n_samples)
            progress.start()

        def on_env_done(result: EnvResult) -> None:
            n = (
                sum(ep.num_samples for ep in result.episodes)
                + result.diverged * cfg.samples_per_episode
            )
            progress.advance(task, n)
            elapsed = progress.tasks[0].elapsed or 0.0
            done = progress.tasks[0].completed
            if elapsed > 0:
                progress.update(task, rate=f"{done / elapsed:,.0f}/s")

        # Started before the dataset is opened: an unreachable cluster fails here, alone.
        with runner:
            console.print(
                f"collecting {len(cfg.env_ids)} environments × {cfg.trajs} trajectories × "
                f"{cfg.duration:g} s at {1 / cfg.sim.control_dt:g} Hz = "
                f"{cfg.total_samples:,} samples"
            )
            try:
                # Not ``with progress``: that would draw the bar before the input checks.
                summary = collect(
                    cfg,
                    out,
                    executor=runner,
                    force=force,
                    resume=resume,
                    on_start=on_start,
                    on_env_done=on_env_done,
                )
            except KeyboardInterrupt:
                console.print(
                    f"[yellow]interrupted:[/] finished environments are kept in {out}.partial; "
                    "rerun with --resume to continue"
                )
                raise typer.Exit(code=130) from None
            finally:
                progress.stop()
        console.print(render_summary(summary))


def register(app: typer.Typer) -> None:
    app.command("collect")(collect_command)
