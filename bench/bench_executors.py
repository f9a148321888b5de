"""Benchmark of the executors: episodes/s of the process pool and of Ray side by side, Ray's
per-task overhead, and the projected time of a whole benchmark spec on N machines.

Usage::

    .venv/bin/python bench/bench_executors.py --run RUN              # cadelac, 40 chirp episodes
    .venv/bin/python bench/bench_executors.py --run RUN --envs 30 --trajs 20   # 600 episodes
    .venv/bin/python bench/bench_executors.py --controller nominal --envs 2 --trajs 5

One chirp evaluation (``--envs × --trajs`` episodes, evaluation seed 7, the realistic world,
direct mode) runs with ``--workers`` processes of the ``process`` executor and on a local Ray
instance with as many CPUs, alternating ``--rounds`` times; Ray's start-up is timed apart
from its run. Both give bit-identical results (checked). Ray's overhead is its run's wall
time over the pool's, minus 1 (goal: <= 5 % on the 600-episode study): the median of the
rounds' ratios, each round's two runs being next to each other under the same outside load.
The per-task overhead is the wall time per no-op task through each executor's ``map``
(``--noop-tasks`` tasks, ``--workers`` at once), so it includes the scheduling, the shared
input's transfer and the result's return (for the pool also its processes' start, which a
benchmark pays once per cell; Ray's workers are started before, as a benchmark starts them
once for all its cells). The projection of ``--spec`` (every cell's
episodes, as ``cadelac benchmark --dry-run`` counts them) on N machines of ``--cores`` cores
assumes every episode costs what one measured episode cost here:
``T(N) = start + (episodes · c + tasks · o) / (N · cores)`` with ``c`` the pool's
core-seconds per episode, ``o`` Ray's per-task overhead in core-seconds and ``start`` Ray's
start-up.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from cadelac.benchmark import episode_count, expand, load_spec
from cadelac.evaluate import EvalConfig, evaluate
from cadelac.evaluate.runner import CHUNK
from cadelac.executors import make_executor
from cadelac.results import EvalResults
from cadelac.scenarios import ScenarioConfig
from cadelac.sim.world import SimConfig

ROOT = Path(__file__).resolve().parents[1]


def noop(shared: Any, i: int) -> int:
    """A task that does nothing: what is left of its wall time is the executor's."""
    return i


def time_noops(executor: Any, n: int, shared: Any) -> float:
    """Wall seconds per task of ``n`` no-op tasks through ``executor.map``."""
    got: list[int] = []
    start = time.perf_counter()
    executor.map(noop, [(i,) for i in range(n)], lambda k, r: got.append(r), shared=shared)
    wall = time.perf_counter() - start
    assert sorted(got) == list(range(n))
    return wall / n


def run_eval(cfg: EvalConfig, executor: Any, out: Path) -> tuple[float, EvalResults]:
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    res = evaluate(cfg, out, executor=executor)
    return time.perf_counter() - start, res.results


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--run", type=Path, help="trained run (for --controller cadelac)")
    ap.add_argument("--controller", default="cadelac")
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--trajs", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--noop-tasks", type=int, default=200)
    ap.add_argument("--spec", type=Path, default=ROOT / "bench" / "specs" / "paper.yaml")
    ap.add_argument("--cores", type=int, default=None, help="cores per machine [--workers]")
    ap.add_argument("--machines", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    args = ap.parse_args()
    if args.controller == "cadelac" and args.run is None:
        ap.error("--controller cadelac needs --run RUN (a trained run)")
    cores = args.cores or args.workers
    console = Console()

    cfg = EvalConfig(
        controller=args.controller,
        scenario="chirp",
        run_dir=str(args.run) if args.run else None,
        scenario_config=ScenarioConfig(envs=args.envs, trajs=args.trajs, seed=7),
        sim=SimConfig(world="realistic"),
    )
    n = args.envs * args.trajs
    tmp = Path(tempfile.mkdtemp(prefix="bench-executors-"))
    try:
        # The MPC's generated code is built once and cached: not part of either run.
        warm = EvalConfig(
            **{**cfg.__dict__, "scenario_config": ScenarioConfig(envs=1, trajs=1, duration=0.1)}
        )
        run_eval(warm, make_executor("inline"), tmp / "warm")

        times: dict[str, list[float]] = {"process": [], "ray": [], "ray_start": []}
        results: dict[str, EvalResults] = {}
        ray_ex = make_executor("ray", workers=args.workers)
        t0 = time.perf_counter()
        ray_ex.start()
        # Ray starts its worker processes on demand: start them (and their imports) here,
        # as a benchmark does once for all its cells.
        time_noops(ray_ex, 2 * args.workers, None)
        times["ray_start"].append(time.perf_counter() - t0)
        try:
            for r in range(args.rounds):
                for name in ("process", "ray"):
                    ex = ray_ex if name == "ray" else make_executor("process", workers=args.workers)
                    wall, res = run_eval(cfg, ex, tmp / f"{name}_{r}")
                    times[name].append(wall)
                    results[name] = res
                    console.print(f"round {r + 1}: {name:8s} {n} episodes in {wall:7.1f} s")
            same = (
                results["process"].aggregate == results["ray"].aggregate
                and results["process"].episodes == results["ray"].episodes
            )
            shared = {"payload": b"\0" * 500_000}  # about a chirp study's episodes
            with make_executor("process", workers=args.workers) as pex:
                task_process = time_noops(pex, args.noop_tasks, shared)
            task_ray = time_noops(ray_ex, args.noop_tasks, shared)
        finally:
            ray_ex.stop()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    p, r = statistics.median(times["process"]), statistics.median(times["ray"])
    start = times["ray_start"][0]
    # Per round (the two runs next to each other, under the same outside load), then the
    # median: on a shared machine the load drifts between rounds more than Ray costs.
    ratios = [b / a for a, b in zip(times["process"], times["ray"], strict=True)]
    overhead = statistics.median(ratios) - 1.0
    overhead_start = overhead + start / p
    core_s = p * args.workers / n  # core-seconds per episode (the pool's)
    per_task_core_s = task_ray * args.workers

    table = Table(title=f"{args.controller} on chirp, {n} episodes, {args.workers} workers")
    for c in ("executor", "wall [s]", "episodes/s", "per no-op task [ms]"):
        table.add_column(c, justify="right")
    table.add_row("process", f"{p:.1f}", f"{n / p:.3f}", f"{1e3 * task_process:.2f}")
    table.add_row("ray", f"{r:.1f}", f"{n / r:.3f}", f"{1e3 * task_ray:.2f}")
    table.add_row("ray start-up (+ its workers)", f"{start:.1f}", "", "")
    console.print(table)
    console.print(f"results identical (aggregates and every episode): {same}")
    console.print(
        f"Ray's overhead: {100 * overhead:+.1f} % of the pool's wall time (median of the "
        f"rounds' ratios {', '.join(f'{x:.3f}' for x in ratios)}); with its start-up "
        f"{100 * overhead_start:+.1f} % on these {n} episodes; goal <= 5 %"
    )

    spec = load_spec(args.spec)
    if spec.runs and args.run is None:
        console.print(f"(no projection of {args.spec}: its cells need a trained run, --run)")
        return
    runs = {k: str(args.run) for k in spec.runs} if args.run else None
    cells = expand(spec, runs)
    episodes = sum(episode_count(c) for c in cells)
    tasks = sum(math.ceil(episode_count(c) / CHUNK) for c in cells)
    proj = Table(title=f"projected {args.spec.name}: {episodes:,} episodes, {tasks:,} tasks")
    proj.add_column("machines", justify="right")
    proj.add_column(f"cores ({cores} each)", justify="right")
    proj.add_column("time", justify="right")
    projection = {}
    for m in args.machines:
        t = start + (episodes * core_s + tasks * per_task_core_s) / (m * cores)
        projection[m] = t
        proj.add_row(str(m), str(m * cores), f"{t / 3600:.2f} h")
    console.print(proj)
    console.print(
        f"(every episode assumed to cost one measured {args.controller} chirp episode: "
        f"{core_s:.2f} core-s; Ray's per-task overhead {1e3 * per_task_core_s:.1f} core-ms)"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "controller": args.controller,
                    "episodes": n,
                    "workers": args.workers,
                    "times": times,
                    "identical": same,
                    "overhead": overhead,
                    "ratios": ratios,
                    "overhead_with_start": overhead_start,
                    "per_task_s": {"process": task_process, "ray": task_ray},
                    "core_s_per_episode": core_s,
                    "projection_s": projection,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
