"""``cadelac train``: fit the context-aware residual DeLaN on a collected dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from cadelac.io.paths import check_output_dir
from cadelac.training import EpochStats, TrainResult, train_from_cli
from cadelac_cli.common import SET_HELP, cli_errors, config_layers, console


class RichTrainProgress:
    """A progress bar over epochs with the latest losses and the throughput."""

    def __init__(self) -> None:
        self.progress = Progress(
            TextColumn("[bold]epoch[/] {task.completed:.0f}/{task.total:.0f}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[losses]}"),
            TextColumn("{task.fields[rate]}"),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        )
        self.task = self.progress.add_task("train", total=None, losses="", rate="")
        self._last_val = ""

    def on_start(self, epochs: int, start_epoch: int, batches_per_epoch: int) -> None:
        self.progress.update(self.task, total=epochs, completed=start_epoch)
        self.progress.start()

    def on_batch(self, epoch: int, batch: int, loss: float, samples_per_s: float) -> None:
        if batch % 10 == 0:
            self.progress.update(
                self.task,
                losses=f"train {loss:.4f}{self._last_val}",
                rate=f"{samples_per_s:,.0f} samples/s",
            )

    def on_epoch(self, stats: EpochStats) -> None:
        self._last_val = f"  val {stats.val_loss:.4f}" + (" *" if stats.best else "")
        self.progress.update(
            self.task,
            completed=stats.epoch,
            losses=f"train {stats.train_loss:.4f}{self._last_val}",
            rate=f"{stats.samples_per_s:,.0f} samples/s",
        )

    def stop(self) -> None:
        self.progress.stop()


def render_result(result: TrainResult) -> Table:
    """Per-joint residual-torque RMSE on the validation envs: learned vs nominal."""
    table = Table(
        title="validation residual-torque RMSE [N·m], "
        f"best epoch {result.best_epoch}/{result.epochs}"
    )
    for col in ("joint", "nominal (τ_res = 0)", "CaDeLaN", "ratio"):
        table.add_column(col, justify="right" if col != "joint" else "left")
    for name, n, m, r in zip(
        result.joint_names,
        result.val_rmse_nominal,
        result.val_rmse_model,
        result.rmse_ratio,
        strict=True,
    ):
        table.add_row(name, f"{n:.4f}", f"{m:.4f}", f"{r:.2f}")
    table.caption = (
        f"{result.samples_per_s:,.0f} samples/s on {result.device}; run: {result.run_dir}"
    )
    return table


def train_command(
    data: Annotated[Path, typer.Option("--data", "-d", help="Collected dataset (HDF5).")],
    run: Annotated[Path, typer.Option("--run", "-r", help="Run directory to create.")],
    preset: Annotated[
        str, typer.Option(help="paper (3000 epochs), quick (CPU-sized) or smoke.")
    ] = "paper",
    epochs: Annotated[int | None, typer.Option(help="Override the number of epochs.")] = None,
    config: Annotated[
        Path | None, typer.Option(help="YAML file with training config keys.")
    ] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help=SET_HELP)] = None,
    resume: Annotated[
        bool, typer.Option(help="Continue the run in --run from its last checkpoint.")
    ] = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Train the context-aware residual DeLaN (encoder + DeLaN jointly, Algorithm 1)."""
    with cli_errors():
        overrides = config_layers(config, set_, "train")
        if not resume:
            check_output_dir(run, "--run")
        bar = RichTrainProgress() if progress else None
        try:
            result = train_from_cli(data, run, preset, epochs, overrides, resume, callbacks=bar)
        finally:
            if bar is not None:
                bar.stop()
        console.print(render_result(result))


def register(app: typer.Typer) -> None:
    """Add ``train`` to the ``cadelac`` app."""
    app.command("train")(train_command)
