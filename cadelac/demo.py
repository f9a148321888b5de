"""``demo``: the whole pipeline end to end on small defaults (collect → train → eval → compare)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from cadelac.collect import CollectConfig, collect
from cadelac.compare import compare
from cadelac.evaluate import EvalConfig, evaluate
from cadelac.scenarios import ScenarioConfig, default_mode
from cadelac.training import train_from_cli

DEMO_CONTROLLERS = ("nominal", "ekf-paper", "ekf", "rls", "cadelac", "oracle")
DEMO_SCENARIOS = ("chirp", "lemniscate", "pick-place")


@dataclass
class DemoReport:
    out: Path
    dataset: Path
    run_dir: Path
    eval_dirs: list[Path] = field(default_factory=list)
    report: Path | None = None


def run_demo(
    out: Path,
    *,
    envs: int = 30,
    trajs: int = 5,
    workers: int | None = None,
    eval_envs: int = 2,
    eval_trajs: int = 1,
    force: bool = False,
    preset: str = "quick",
    log: Callable[[str], None] = print,
) -> DemoReport:
    """Collect into ``out/dataset.h5`` (reused unless ``force``), train ``preset`` into
    ``out/run`` (resumed if it exists), evaluate every demo controller on every demo scenario
    into ``out/eval/`` and compare them into ``out/report/``."""
    out.mkdir(parents=True, exist_ok=True)
    dataset = out / "dataset.h5"
    rep = DemoReport(out=out, dataset=dataset, run_dir=out / "run")
    if not dataset.exists() or force:
        log(f"[1/4] collect {envs} payload environments × {trajs} trajectories → {dataset}")
        s = collect(
            CollectConfig(envs=envs, trajs=trajs, seed=0), dataset, workers=workers, force=True
        )
        log(f"      {s.samples:,} samples in {s.seconds:.1f} s")
    else:
        log(f"[1/4] reusing {dataset}")

    run_dir = rep.run_dir
    log(f"[2/4] train the {preset} preset → {run_dir}")
    train_from_cli(data=dataset, run=run_dir, preset=preset, resume=run_dir.exists())

    log(f"[3/4] evaluate {', '.join(DEMO_CONTROLLERS)} on {', '.join(DEMO_SCENARIOS)}")
    for scn in DEMO_SCENARIOS:
        for c in DEMO_CONTROLLERS:
            d = out / "eval" / f"{c}_{scn}"
            cfg = EvalConfig(
                controller=c,
                scenario=scn,
                mode=default_mode(scn),
                run_dir=str(run_dir),
                scenario_config=ScenarioConfig(envs=eval_envs, trajs=eval_trajs, seed=1),
            )
            res = evaluate(cfg, d, workers=workers or 1, force=True)
            a = res.results.aggregate
            log(f"      {scn:<11} {c:<8} EE RMSE {1e3 * a.ee_rmse:7.2f} mm, diverged {a.diverged}")
            rep.eval_dirs.append(d)
    log("[4/4] compare")
    _, rep.report = compare(rep.eval_dirs, out / "report")
    return rep
