"""``demo``: the whole pipeline end to end on small defaults (collect → train → eval → compare)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from cadelac.collect import CollectConfig, collect
from cadelac.compare import HTML_FILE, compare
from cadelac.errors import CadelacError
from cadelac.evaluate import EvalConfig, evaluate
from cadelac.report.gl import probe_backend
from cadelac.report.render import RenderSettings
from cadelac.report.videos import VideoPlan
from cadelac.scenarios import ScenarioConfig, default_mode
from cadelac.training import train_from_cli

DEMO_CONTROLLERS = ("nominal", "ekf-paper", "ekf", "rls", "cadelac", "oracle")
DEMO_SCENARIOS = ("chirp", "lemniscate", "pick-place")
DEMO_VIDEO = (("nominal", "cadelac"), ("pick-place",))
"""The demo's one video: nominal vs CaDeLaC side by side on the pick-and-place episode,
where the payload changes four times (one video keeps ``make demo`` short)."""
DEMO_VIDEO_FPS = 20
"""Its frame rate: two 640x480 tiles per frame; 20 fps rather than the default 30 saves a
third of the rendering time (``bench/bench_render.py --side-by-side --fps 20``)."""


@dataclass
class DemoReport:
    out: Path
    dataset: Path
    run_dir: Path
    eval_dirs: list[Path] = field(default_factory=list)
    report: Path | None = None  # report.md
    page: Path | None = None  # report.html, what to open
    video_skipped: str | None = None  # why the demo has no video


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
    into ``out/eval/`` and compare them into ``out/report/`` (its page, ``report.html``, with
    the side-by-side video of :data:`DEMO_VIDEO` when offscreen OpenGL works)."""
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
    plan = VideoPlan()
    pair, scenarios = DEMO_VIDEO
    if set(pair) <= set(DEMO_CONTROLLERS) and set(scenarios) <= set(DEMO_SCENARIOS):
        try:
            probe_backend()
            plan = VideoPlan(
                side_by_side=pair,
                scenarios=scenarios,
                settings=RenderSettings(fps=DEMO_VIDEO_FPS),
            )
        except CadelacError as exc:
            # Without offscreen OpenGL the report is still worth having: say why it has
            # no video.
            rep.video_skipped = str(exc)
            log(f"      no video: {exc}")
    _, rep.report = compare(rep.eval_dirs, out / "report", videos=plan)
    rep.page = rep.report.parent / HTML_FILE
    return rep
