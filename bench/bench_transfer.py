"""Zero-shot transfer: deploy controllers on franky-sim's FR3 with a physical payload.

    .venv/bin/python bench/bench_transfer.py --run runs/fr3 --out runs/transfer
    .venv/bin/python bench/bench_transfer.py --run RUN --out OUT --duration 3   # smoke size

For every case and controller a fresh ``cadelac sim-server`` (franky-sim's MuJoCo FR3, an
independently written world the model never trained in) starts on a free loopback address
with the case's payload, and ``cadelac deploy --robot pylibfranka://HOST --sim-control
HOST:PORT`` runs the controller on it (a fresh server per run: every controller starts from
the same world state). The payload is physical only: the robot's model is never told.

Cases (the paper's hardware experiments):

* ``lemniscate-0.3kg`` / ``-1.3kg`` / ``-2.3kg``: the lemniscate's episodes 0, 1, 2, whose
  payloads are 0.3 / 1.3 / 2.3 kg at 5 cm below the hand; the server starts with it.
* ``pick-place``: the bare hand, then the scenario's four events (3 kg picked at 5.0 s,
  dropped at 11.5 s, 2 kg picked at 18.0 s, dropped at 24.5 s), sent by the deploy loop
  through the server's control channel at their tracking time.

Time scale: each case runs at the least ``--time-scale`` that keeps the reference's peak
joint speed under 95 % of the FR3's velocity guard (:func:`cadelac.deploy.runner.
fitting_time_scale`, the same rule ``cadelac deploy`` applies); for the FR3 both references
fit at 1 (the lemniscate peaks at 0.70 of the guard on joint 3, pick-place at 0.23), so they
run at full speed, as on the paper's FR3. The chosen scale and its reason are in
``bench_transfer.json``.

Outputs: ``OUT/<case>/<controller>/`` (each deploy's ``eval_results.json``, ``episodes.h5``,
``loop.h5``, the sim server's log), ``OUT/report/`` (``cadelac compare`` over all of them: per
joint position/velocity RMSE, residual-torque RMSE, EE RMSE reduction vs nominal, t_total /
t_model p50/p99 and the loop's real-time table: missed/late cycles, jitter, feed-forward age)
and ``OUT/bench_transfer.json`` (per run: stop reason, time scale, payload changes).
Real-time figures depend on the machine's load: franky-sim steps its physics in Python.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cadelac.deploy.sim_server import free_loopback_address

CONTROLLERS = ("nominal", "ekf", "rls", "cadelac")
NEEDS_RUN = {"cadelac"}


@dataclass(frozen=True)
class Case:
    name: str
    reference: str
    episode: int
    payload_mass: float  # [kg] on the server at start
    payload_com: tuple[float, float, float]  # [m], hand frame


def cases() -> dict[str, Case]:
    """The cases, their payloads taken from the scenarios themselves."""
    from cadelac.deploy.reference import load_reference
    from cadelac.robot import get_robot

    spec = get_robot("fr3")
    out = {}
    for e in range(3):
        p = load_reference("lemniscate", spec, episode=e, duration=None, seed=1).payload
        name = f"lemniscate-{p.mass:g}kg"
        out[name] = Case(name, "lemniscate", e, p.mass, p.com)
    out["pick-place"] = Case("pick-place", "pick-place", 0, 0.0, (0.0, 0.0, 0.0))
    return out


class SimServerProcess:
    """``cadelac sim-server`` in its own process group; its output goes to ``log``."""

    def __init__(self, case: Case, log: Path) -> None:
        self.host, self.port = free_loopback_address()
        com = [str(c) for c in case.payload_com]
        cmd = [sys.executable, "-m", "cadelac_cli.main", "sim-server"]
        cmd += ["--host", self.host, "--port", str(self.port)]
        cmd += ["--payload-mass", str(case.payload_mass), "--payload-com", *com]
        self._log = log.open("w")
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            self._log.flush()
            if line.startswith("sim-server ready"):
                self._ready.set()

    def wait_ready(self, timeout: float = 180.0) -> None:
        if not self._ready.wait(timeout):
            self.stop()
            raise RuntimeError(f"sim-server not ready in {timeout:.0f} s (see {self._log.name})")

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        self._reader.join(5)
        self._log.close()


def run_one(case: Case, controller: str, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """One deploy of ``controller`` on a fresh sim server for ``case``."""
    out.mkdir(parents=True, exist_ok=True)
    server = SimServerProcess(case, out / "sim_server.log")
    try:
        server.wait_ready()
        cmd = [sys.executable, "-m", "cadelac_cli.main", "deploy"]
        cmd += ["--robot", f"pylibfranka://{server.host}", "--arm", "fr3"]
        cmd += ["--sim-control", f"{server.host}:{server.port}", "--controller", controller]
        cmd += ["--reference", case.reference, "--episode", str(case.episode)]
        cmd += ["--time-scale", str(args.time_scales[case.name][0]), "--out", str(out), "--force"]
        if controller in NEEDS_RUN or args.run_all:
            cmd += ["--run", str(args.run)]
        if args.duration is not None:
            cmd += ["--duration", str(args.duration)]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
        wall = time.perf_counter() - t0
        (out / "deploy.log").write_text(p.stdout + p.stderr)
    finally:
        server.stop()
    row: dict[str, Any] = {"case": case.name, "controller": controller, "rc": p.returncode}
    row["wall_s"] = round(wall, 1)
    summary = out / "deploy_summary.json"
    if summary.is_file():
        d = json.loads(summary.read_text())
        row.update(
            stop_reason=d["stop_reason"],
            completed=d["completed"],
            time_scale=d["time_scale"],
            payload_changes=d.get("sim_server", {}).get("payload_changes"),
            missed_cycles=d["timing"].get("missed_cycles"),
            late_cycles=d["timing"].get("late_cycles"),
        )
    else:
        row["error"] = (p.stderr or p.stdout).strip().splitlines()[-1:]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="FR3-trained run (cadelac train)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--cases", default=None, help="comma-separated (default: all four)")
    ap.add_argument("--duration", type=float, default=None, help="seconds per reference")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per deploy")
    ap.add_argument(
        "--run-all", action="store_true", help="pass --run to every controller, not only cadelac"
    )
    args = ap.parse_args()
    from cadelac.deploy import DeployConfig
    from cadelac.deploy.runner import fitting_time_scale, trained_robot

    if trained_robot(args.run) != "fr3":
        raise SystemExit(f"{args.run}: not an FR3-trained run (cadelac collect --robot fr3)")
    all_cases = cases()
    names = args.cases.split(",") if args.cases else list(all_cases)
    unknown = [n for n in names if n not in all_cases]
    if unknown:
        raise SystemExit(f"unknown case(s) {unknown}; choose from {list(all_cases)}")
    controllers = args.controllers.split(",")
    args.time_scales = {}
    for n in names:
        c = all_cases[n]
        cfg = DeployConfig(
            robot="pylibfranka://127.0.0.1",
            arm="fr3",
            reference=c.reference,
            episode=c.episode,
            duration=args.duration,
        )
        s, why = fitting_time_scale(cfg)
        args.time_scales[n] = (s, why or "peak joint speed within 95 % of the velocity guard")
    rows = []
    for n in names:
        for ctrl in controllers:
            row = run_one(all_cases[n], ctrl, args, args.out / n / ctrl)
            rows.append(row)
            print(json.dumps(row), flush=True)
    dirs = [args.out / r["case"] / r["controller"] for r in rows if "stop_reason" in r]
    report = subprocess.run(
        [
            sys.executable,
            "-m",
            "cadelac_cli.main",
            "compare",
            *map(str, dirs),
            "--out",
            str(args.out / "report"),
        ],
        capture_output=True,
        text=True,
    )
    (args.out / "compare.log").write_text(report.stdout + report.stderr)
    summary = {
        "run": str(args.run),
        "time_scale": {n: {"scale": s, "why": w} for n, (s, w) in args.time_scales.items()},
        "duration": args.duration,
        "runs": rows,
        "report": str(args.out / "report" / "report.md") if report.returncode == 0 else None,
    }
    (args.out / "bench_transfer.json").write_text(json.dumps(summary, indent=2))
    print(report.stdout[-20000:])
    if report.returncode != 0:
        print(report.stderr, file=sys.stderr)
        raise SystemExit(1)


if __name__ == "__main__":
    main()
