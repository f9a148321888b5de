"""``cadelac render``: a rollout video from ``cadelac eval`` logs (several: side by side)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cadelac.io.paths import check_output_file
from cadelac.report.render import RenderSettings, load_track, render_video, video_path
from cadelac.report.videos import VIDEO_DIR
from cadelac_cli.common import cli_errors, console


def render_command(
    eval_dirs: Annotated[
        list[Path],
        typer.Argument(
            help="Directories written by `cadelac eval`; two or more render side by side "
            "(the same episode of each)."
        ),
    ],
    episode: Annotated[
        str | None, typer.Option(help="Episode name, e.g. e001_t000 [default: the first].")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Video file: .mp4 (H.264) or .gif [default: EVAL_DIR/videos/EPISODE.mp4, "
            "side by side EPISODE_A_vs_B.mp4]."
        ),
    ] = None,
    fps: Annotated[int, typer.Option(help="Frames per second.")] = 30,
    width: Annotated[int, typer.Option(help="Width of one controller's tile [px].")] = 640,
    height: Annotated[int, typer.Option(help="Height [px].")] = 480,
    seconds: Annotated[
        float | None, typer.Option(help="Render only the first SECONDS of the episode.")
    ] = None,
) -> None:
    """Replay logged joint angles in MuJoCo offscreen (no controller runs) into a video."""
    with cli_errors():
        settings = RenderSettings(width=width, height=height, fps=fps, max_seconds=seconds)
        tracks = [load_track(d, episode) for d in eval_dirs]
        name = tracks[0].episode.name
        if out is None:
            stem = name if len(tracks) == 1 else f"{name}_{'_vs_'.join(t.label for t in tracks)}"
            out = eval_dirs[0] / VIDEO_DIR / f"{stem}.mp4"
        # Checked before any frame is drawn; the folder is made by render_video.
        target, _ = video_path(check_output_file(out))
        res = render_video(tracks, check_output_file(target), settings)
        console.print(
            f"video: [bold]{res.path}[/] ({res.frames} frames, {res.seconds:.1f} s, {res.format})",
            soft_wrap=True,
        )


def register(app: typer.Typer) -> None:
    app.command("render")(render_command)
