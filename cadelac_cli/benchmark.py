"""``cadelac benchmark``: every (controller, scenario, setting) cell of a YAML spec, cached
by a hash of its config, on one executor; then the comparison report."""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from cadelac.benchmark import CellOutcome, episode_count, expand, is_done, load_spec, run_benchmark
from cadelac.benchmark.runner import cell_dir
from cadelac.errors import ConfigError
from cadelac.executors import DEFAULT_EXECUTOR
from cadelac.io.paths import check_output_dir
from cadelac_cli.common import EXECUTOR_HELP, RAY_ADDRESS_HELP, cli_errors, cli_executor, console


def parse_runs(items: list[str]) -> dict[str, str]:
    """``--run NAME=PATH`` items."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ConfigError(f"--run takes NAME=PATH (a run the spec names), got {item!r}")
        out[name] = path
    return out


def cells_table(title: str, rows: Sequence[Sequence[str]]) -> Table:
    table = Table(title=title)
    for c in ("cell", "scenario", "mode", "setting", "seed", "run", "episodes", "status"):
        table.add_column(c, justify="right" if c in ("seed", "episodes") else "left")
    for r in rows:
        table.add_row(*(escape(x) for x in r))
    return table


def benchmark_command(
    spec: Annotated[
        Path, typer.Argument(help="Benchmark spec (YAML), e.g. bench/specs/paper.yaml.")
    ],
    out: Annotated[
        Path | None, typer.Option(help="Output directory [default: runs/benchmark/SPEC-NAME].")
    ] = None,
    run: Annotated[
        list[str] | None,
        typer.Option("--run", help="NAME=PATH: use PATH for the spec's trained run NAME."),
    ] = None,
    executor: Annotated[str, typer.Option(help=EXECUTOR_HELP)] = DEFAULT_EXECUTOR,
    ray_address: Annotated[str | None, typer.Option("--ray-address", help=RAY_ADDRESS_HELP)] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            help="Parallel processes [default: all cores]; with --executor ray, tasks at "
            "once [default: the cluster's CPUs]."
        ),
    ] = None,
    dry_run: Annotated[
        bool,
        typer.Option("--dry-run", help="Print the cells and their episode counts; run nothing."),
    ] = False,
    figures: Annotated[bool, typer.Option(help="Draw the report's figures.")] = True,
) -> None:
    """Run a whole benchmark: each cell once (finished cells are reused), then the report."""
    with cli_errors():
        parsed = load_spec(spec)
        cells = expand(parsed, parse_runs(run or []))
        out_dir = check_output_dir(out or Path("runs") / "benchmark" / spec.stem)
        runner = cli_executor(executor, workers, ray_address)
        counts = {c.key: episode_count(c) for c in cells}
        done = {c.key for c in cells if is_done(out_dir, c)}
        total = sum(counts.values())
        left = sum(n for k, n in counts.items() if k not in done)
        if dry_run:
            rows = [
                (
                    c.label,
                    c.scenario.name,
                    c.config.mode,
                    c.setting or "-",
                    str(c.seed),
                    c.run or "-",
                    str(counts[c.key]),
                    "done" if c.key in done else "to run",
                )
                for c in cells
            ]
            console.print(cells_table(f"benchmark {spec} -> {out_dir}", rows))
            console.print(
                f"{len(cells)} cells, {total:,} episodes; {len(cells) - len(done)} cells "
                f"with {left:,} episodes to run"
            )
            return
        progress = Progress(
            TextColumn("[bold]benchmark {task.fields[cell]}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("episodes"),
            TimeElapsedColumn(),
            console=console,
        )
        task = progress.add_task("benchmark", total=left, cell="")
        base = 0  # episodes of the cells finished in this run

        def on_progress(o: CellOutcome, done_eps: int, n: int) -> None:
            if not progress.live.is_started:
                progress.start()
            progress.update(
                task, completed=base + done_eps, cell=f"{o.cell.label}/{o.cell.scenario.name}"
            )

        def on_cell(o: CellOutcome) -> None:
            nonlocal base
            if o.status == "ran":
                base += o.episodes
                progress.update(task, completed=base)
            ee = float(o.aggregate.get("ee_rmse", float("nan")))
            progress.console.print(
                f"{escape(o.cell.label):>24} {escape(o.cell.scenario.name):<12} "
                f"{o.episodes:5d} episodes  EE RMSE {1e3 * ee:7.1f} mm  "
                + ("cached" if o.status == "cached" else f"{o.seconds:.0f} s"),
                highlight=False,
            )

        # Started first (an unreachable cluster fails alone), and only when there is work.
        with runner if left else contextlib.nullcontext():
            console.print(
                f"benchmark {escape(str(spec))}: {len(cells)} cells, {total:,} episodes "
                f"({left:,} to run) into {escape(str(out_dir))}"
            )
            if left:
                console.print(f"running on {escape(runner.description)}", highlight=False)
            try:
                result = run_benchmark(
                    cells,
                    out_dir,
                    runner,
                    figures=figures,
                    on_cell=on_cell,
                    on_progress=on_progress,
                )
            finally:
                progress.stop()
        for r in result.reports:
            console.print(f"report: [bold]{escape(str(r))}[/]", soft_wrap=True)
        console.print(
            f"cells in {escape(str(cell_dir(out_dir, cells[0]).parents[1]))}", soft_wrap=True
        )


def register(app: typer.Typer) -> None:
    app.command("benchmark")(benchmark_command)
