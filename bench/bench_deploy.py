"""Loop timing of ``cadelac deploy``: period jitter, missed cycles, compute time, MPC latency.

    .venv/bin/python bench/bench_deploy.py                       # sim backend, lqr, process
    .venv/bin/python bench/bench_deploy.py --controller nominal --feedforward thread
    .venv/bin/python bench/bench_deploy.py --robot franky://127.0.0.1 --arm fr3   # franky-sim

Prints one JSON object (the deploy's timing summary plus the tracking RMSE). Real-time
numbers depend on the machine's load; run it on an idle one.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from cadelac.deploy import DeployConfig, LoopConfig, deploy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="sim")
    ap.add_argument("--arm", default=None)
    ap.add_argument("--controller", default="lqr")
    ap.add_argument("--run", default=None)
    ap.add_argument("--factory", default=None, help="module:callable policy factory")
    ap.add_argument("--feedforward", default="process", choices=["process", "thread", "inline"])
    ap.add_argument("--reference", default="pick-place")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--time-scale", type=float, default=1.0)
    args = ap.parse_args()
    cfg = DeployConfig(
        robot=args.robot,
        arm=args.arm,
        controller=args.controller,
        run_dir=args.run,
        factory=args.factory,
        reference=args.reference,
        duration=args.duration,
        time_scale=args.time_scale,
        feedforward=args.feedforward,
        loop=LoopConfig(settle_time=0.5),
    )
    with tempfile.TemporaryDirectory() as tmp:
        s = deploy(cfg, Path(tmp) / "bench", confirm=lambda q: True).summary
    d = s["deploy"]
    print(
        json.dumps(
            {
                "robot": d["robot"],
                "controller": args.controller,
                "feedforward": d["feedforward"],
                "stop_reason": d["stop_reason"],
                "position_rmse": s["episodes"][0]["position_rmse"] if s["episodes"] else None,
                "timing": d["timing"],
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
