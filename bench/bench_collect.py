"""Benchmark of ``cadelac collect``: throughput, projected full-dataset time, tracking stats.

Usage::

    .venv/bin/python bench/bench_collect.py                 # 4 envs x 5 trajs x 10 s, all cores
    .venv/bin/python bench/bench_collect.py --profile       # + cProfile of one environment
    .venv/bin/python bench/bench_collect.py --full          # the real 1.01 M-sample dataset

Runs (i) ``collect`` with every core on ``--envs`` environments (env 0 unloaded plus
payloads), end to end including process start-up and the HDF5 merge, and (ii) one
environment in this process for the per-core rate. Projects the time of the paper's
1,010,000-sample dataset (101 environments x 20 x 10 s at 50 Hz) as the fixed cost of the
parallel run (process start-up, merge) plus the samples at the measured steady rate, and
reports the tracking error and torque saturation seen in the data.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from cadelac.collect import CollectConfig, EnvResult, collect, collect_env
from cadelac.collect.runner import default_workers
from cadelac.io import open_dataset

FULL_SAMPLES = 1_010_000  # the paper's dataset: (100 + 1) envs x 20 trajs x 500 samples
GOAL_S = 300.0  # full dataset within 5 minutes on 2 cores


def tracking_stats(path: Path) -> dict[str, np.ndarray | float]:
    """Max and RMS |q - q_ref| per joint [rad], unloaded vs loaded, and |qd| max [rad/s]."""
    unloaded: list[np.ndarray] = []
    loaded: list[np.ndarray] = []
    qd_max = 0.0
    with open_dataset(path) as ds:
        for ep in ds.episodes(dtype=np.float64):
            err = ep.q - ep.q_ref
            (unloaded if ep.env_id == 0 else loaded).append(err)
            qd_max = max(qd_max, float(np.abs(ep.qd).max()))
    out: dict[str, np.ndarray | float] = {"qd_max": qd_max}
    for name, errs in (("unloaded", unloaded), ("loaded", loaded)):
        if errs:
            e = np.concatenate(errs)
            out[f"{name}_max"] = np.abs(e).max(axis=0)
            out[f"{name}_rms"] = np.sqrt((e**2).mean(axis=0))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=3, help="payload envs (plus unloaded env 0)")
    parser.add_argument("--trajs", type=int, default=5)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--workers", type=int, default=default_workers())
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", action="store_true", help="cProfile one environment")
    parser.add_argument("--full", action="store_true", help="paper size: 100 envs x 20 x 10 s")
    args = parser.parse_args()
    console = Console()
    if args.full:
        args.envs, args.trajs, args.duration = 100, 20, 10.0

    cfg = CollectConfig(envs=args.envs, trajs=args.trajs, duration=args.duration, seed=args.seed)
    env_seconds: list[float] = []

    def on_env_done(result: EnvResult) -> None:
        env_seconds.append(result.seconds)

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.h5"
        t0 = time.perf_counter()
        summary = collect(cfg, out, workers=args.workers, on_env_done=on_env_done)
        wall = time.perf_counter() - t0
        size_mb = out.stat().st_size / 1e6
        stats = tracking_stats(out)
    busy = sum(env_seconds)  # CPU-seconds spent inside collect_env, over all workers
    steady_rate = summary.samples / busy * args.workers  # samples/s once the pool runs
    fixed = max(wall - busy / args.workers, 0.0)  # start-up + merge + imbalance [s]
    projected = fixed + FULL_SAMPLES / steady_rate

    # Per-core rate: one payload environment in this process (model build included).
    one = CollectConfig(envs=1, trajs=args.trajs, duration=args.duration, seed=args.seed)
    t0 = time.perf_counter()
    res = collect_env(one, 1)
    single = time.perf_counter() - t0
    single_rate = sum(ep.num_samples for ep in res.episodes) / single

    par_rate = summary.samples / wall
    table = Table(title="cadelac collect benchmark")
    table.add_column("run")
    table.add_column("samples", justify="right")
    table.add_column("wall [s]", justify="right")
    table.add_column("samples/s", justify="right")
    table.add_column("full 1.01 M [s]", justify="right")
    table.add_row(
        f"collect, {args.workers} workers, {len(cfg.env_ids)} envs x {cfg.trajs} x "
        f"{cfg.duration:g} s (end to end, {size_mb:.1f} MB)",
        f"{summary.samples:,}",
        f"{wall:.2f}",
        f"{par_rate:,.0f}",
        f"{FULL_SAMPLES / par_rate:.0f} (naive)",
    )
    table.add_row(
        f"  same run, steady rate (fixed cost {fixed:.1f} s)",
        "",
        f"{busy / args.workers:.2f}",
        f"{steady_rate:,.0f}",
        f"{projected:.0f} (fixed + steady)",
    )
    table.add_row(
        "one env in-process (per core)",
        f"{one.trajs * one.samples_per_episode:,}",
        f"{single:.2f}",
        f"{single_rate:,.0f}",
        f"{FULL_SAMPLES / single_rate:.0f} (1 core), "
        f"{FULL_SAMPLES / single_rate / args.workers:.0f} ({args.workers} cores, ideal)",
    )
    console.print(table)
    verdict = "meets" if projected <= GOAL_S else "MISSES"
    console.print(
        f"goal: full dataset <= {GOAL_S:.0f} s on 2 cores -> projected {projected:.0f} s "
        f"with {args.workers} workers ({verdict} it)"
    )

    st = Table(title="tracking and saturation in the benchmark data")
    st.add_column("metric")
    for j in range(7):
        st.add_column(f"j{j + 1}", justify="right")
    for key in ("unloaded_max", "unloaded_rms", "loaded_max", "loaded_rms"):
        if key in stats:
            vals = np.asarray(stats[key])
            st.add_row(f"{key.replace('_', ' ')} |q - q_ref| [rad]", *(f"{v:.3f}" for v in vals))
    console.print(st)
    console.print(
        f"samples with a clamped torque: {100 * summary.saturated_fraction:.1f} %; "
        f"diverged episodes: {summary.diverged}; max |qd| {float(stats['qd_max']):.2f} rad/s"
    )

    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        collect_env(CollectConfig(envs=1, trajs=2, duration=args.duration, seed=1), 1)
        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(15)
        console.print(buf.getvalue())


if __name__ == "__main__":
    main()
