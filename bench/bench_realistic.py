"""Closed-loop benchmark in the realistic world: every MPC on chirp, the figure eight and
pick-place, then one comparison report.

Usage::

    .venv/bin/python bench/bench_realistic.py --run RUN --out runs/bench_realistic
    .venv/bin/python bench/bench_realistic.py --run RUN --out OUT --envs 30 --trajs 20  # 600
    .venv/bin/python bench/bench_realistic.py --out OUT --controllers nominal ekf rls oracle

Each (controller, scenario) is one ``cadelac eval`` (library call, same defaults): chirp in
direct mode on ``envs × trajs`` unseen payloads (evaluation seed 7, the data's is 0), the
lemniscate with 0.3 / 1.3 / 2.3 kg and pick-place in robot mode (the paper's 1 kHz law). An
evaluation that already finished in ``OUT`` is reused, an interrupted one resumes (rerun the
same command). ``--paper-mpc`` adds ``cadelac`` with the paper's literal MPC form (no flange
projection, torque cost on ``u``) as controller ``cadelac-paper-mpc`` in the report. The
report (``OUT/report/report.md``) is what ``cadelac compare`` writes.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from cadelac.compare import compare
from cadelac.evaluate import EvalConfig, evaluate
from cadelac.results import RESULTS_FILE
from cadelac.scenarios import ScenarioConfig, default_mode

SCENARIOS = ("chirp", "lemniscate", "pick-place")
PAPER_MPC = {"residual_projection": "none", "torque_cost": "absolute"}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--run", type=Path, help="trained run (needed for cadelac)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--envs", type=int, default=10)
    ap.add_argument("--trajs", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--world", default="realistic", choices=("realistic", "ideal"))
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument(
        "--controllers",
        nargs="+",
        default=["nominal", "ekf-paper", "ekf", "rls", "oracle", "cadelac"],
    )
    ap.add_argument("--paper-mpc", action="store_true", help="also cadelac with the paper's MPC")
    args = ap.parse_args()

    from cadelac.sim.world import SimConfig

    jobs: list[tuple[str, str, dict]] = [(c, c, {}) for c in args.controllers]
    if args.paper_mpc:
        jobs.append(("cadelac-paper-mpc", "cadelac", {"mpc": dict(PAPER_MPC)}))
    dirs: list[Path] = []
    for scenario in args.scenarios:
        for label, controller, options in jobs:
            out = args.out / f"{label}_{scenario}"
            dirs.append(out)
            if (out / RESULTS_FILE).exists():
                print(f"{label:>18} {scenario:<10} done already ({out})", flush=True)
                continue
            cfg = EvalConfig(
                controller=controller,
                scenario=scenario,
                run_dir=str(args.run) if controller == "cadelac" and args.run else None,
                mode=default_mode(scenario),
                scenario_config=ScenarioConfig(envs=args.envs, trajs=args.trajs, seed=7),
                sim=SimConfig(world=args.world),
                options=options,
            )
            start = time.perf_counter()
            res = evaluate(cfg, out, workers=args.workers)
            agg = res.results.aggregate
            print(
                f"{label:>18} {scenario:<10} {agg.episodes:4d} episodes, "
                f"{agg.diverged:3d} diverged, EE RMSE {1e3 * agg.ee_rmse:7.1f} mm "
                f"({time.perf_counter() - start:.0f} s)",
                flush=True,
            )
            if label != controller:  # the report's row name
                path = out / RESULTS_FILE
                data = json.loads(path.read_text())
                data["controller"] = label
                tmp = path.with_suffix(".json.tmp")
                tmp.write_text(json.dumps(data, indent=2))
                os.replace(tmp, path)
    _, report = compare(dirs, args.out / "report")
    print(f"report: {report}")


if __name__ == "__main__":
    main()
