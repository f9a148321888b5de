"""Accuracy benchmark: residual-torque RMSE on held-out payloads, learned vs nominal.

Usage::

    .venv/bin/python bench/bench_delan_accuracy.py        # collect 100 envs, quick preset
    .venv/bin/python bench/bench_delan_accuracy.py --envs 30 --epochs 40
    .venv/bin/python bench/bench_delan_accuracy.py --data d.h5 --preset quick --epochs 60

Collects (unless ``--data`` is given) a dataset with ``cadelac collect --envs N --trajs 5``,
trains the given preset into a fresh run directory and prints, per joint, the validation
RMSE of the residual torque for the nominal model (which predicts zero residual) and the
learned model, and their ratio. Goal: ratio <= 0.35 on every joint (the paper reports
0.12-0.42x in simulation).

Measured with the same two commands run by hand (``cadelac collect --envs 100 --trajs 5``,
``cadelac train --preset quick``; 17 s + 22 min on 2 cores): ratios [0.22, 0.16, 0.16, 0.13,
0.14, 0.10, 0.14]. With 30 envs the quick preset gives [0.35, 0.23, 0.24, 0.21, 0.19, 0.25,
0.57] (joint 7 misses): the default is 100.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

from cadelac.training import train_from_cli
from cadelac_cli.train import RichTrainProgress, render_result

GOAL = 0.35


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--envs", type=int, default=100)
    ap.add_argument("--trajs", type=int, default=5)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--run", type=Path, default=None, help="run directory (default: a temp dir)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_delan_"))
    data = args.data
    if data is None:
        data = tmp / "data.h5"
        cmd = [sys.executable, "-m", "cadelac_cli.main", "collect", "--envs", str(args.envs)]
        cmd += ["--trajs", str(args.trajs), "--out", str(data)]
        subprocess.run(cmd, check=True)
    run = args.run or tmp / "run"
    bar = RichTrainProgress()
    t0 = time.perf_counter()
    try:
        result = train_from_cli(data, run, args.preset, args.epochs, callbacks=bar)
    finally:
        bar.stop()
    console = Console()
    console.print(render_result(result))
    worst = max(result.rmse_ratio)
    verdict = "PASS" if worst <= GOAL else "FAIL"
    console.print(
        f"{verdict}: worst joint ratio {worst:.2f} (goal <= {GOAL}); {result.epochs} epochs in "
        f"{time.perf_counter() - t0:.0f} s; val envs {result.extra['val_envs']}"
    )


if __name__ == "__main__":
    main()
