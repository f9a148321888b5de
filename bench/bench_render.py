"""Benchmark of rollout rendering: a 26 s pick-place at 30 fps and 640x480, goal <= 60 s.

Usage::

    .venv/bin/python bench/bench_render.py                  # one controller, 780 frames
    .venv/bin/python bench/bench_render.py --side-by-side   # two tiles per frame (the demo's)
    .venv/bin/python bench/bench_render.py --frames 60      # a quick look

Logs the pick-place scenario (26 s, four payload events) with the LQR controller, whose
rollout takes a second (what is rendered does not depend on the controller: the video
replays the logged joint angles), then times :func:`cadelac.report.render.render_video`
end to end: building the visual model from the URDF's meshes, the offscreen OpenGL context
(EGL, or ``MUJOCO_GL=osmesa``), every frame and the H.264 encoding through imageio-ffmpeg.
Reports the wall time against the goal, the time per frame and the file's size.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from cadelac.evaluate import EvalConfig, ScenarioConfig, evaluate
from cadelac.report.render import RenderSettings, load_track, render_video

GOAL_S = 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument(
        "--frames", type=int, default=None, help="render only this many frames (default: all)"
    )
    parser.add_argument(
        "--side-by-side", action="store_true", help="two tiles per frame (lqr and nominal)"
    )
    args = parser.parse_args()
    console = Console()
    with tempfile.TemporaryDirectory(prefix="bench_render_") as tmp:
        root = Path(tmp)
        controllers = ("lqr", "nominal") if args.side_by_side else ("lqr",)
        t0 = time.perf_counter()
        for c in controllers:
            evaluate(
                EvalConfig(controller=c, scenario="pick-place", scenario_config=ScenarioConfig()),
                root / c,
            )
        log_s = time.perf_counter() - t0
        tracks = [load_track(root / c) for c in controllers]
        seconds = None if args.frames is None else (args.frames - 1) / args.fps
        settings = RenderSettings(
            width=args.width, height=args.height, fps=args.fps, max_seconds=seconds
        )
        t0 = time.perf_counter()
        res = render_video(tracks, root / "bench.mp4", settings)
        render_s = time.perf_counter() - t0
        size = res.path.stat().st_size

    table = Table(title="rollout rendering (pick-place)")
    for col in ("quantity", "value"):
        table.add_column(col, justify="right" if col == "value" else "left")
    episode_s = float(tracks[0].episode.t[-1] - tracks[0].episode.t[0])
    table.add_row("episode", f"{episode_s:.2f} s, {len(controllers)} tile(s)")
    table.add_row(
        "video", f"{res.frames} frames, {args.width}x{args.height} per tile, {args.fps} fps"
    )
    table.add_row("logging the rollout(s)", f"{log_s:.1f} s")
    table.add_row("render + encode, wall", f"{render_s:.1f} s")
    table.add_row("per frame", f"{1e3 * render_s / max(res.frames, 1):.1f} ms")
    table.add_row("file", f"{res.format}, {size / 1e6:.2f} MB")
    table.add_row("GL backend", os.environ.get("MUJOCO_GL") or "egl")
    table.add_row("CPU cores", str(os.cpu_count()))
    console.print(table)
    if args.frames is None and not args.side_by_side:
        verdict = "[green]meets[/]" if render_s <= GOAL_S else "[red]misses[/]"
        console.print(f"{verdict} the goal of {GOAL_S:.0f} s for the 26 s episode")


if __name__ == "__main__":
    main()
