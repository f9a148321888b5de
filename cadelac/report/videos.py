"""Which rollout videos exist and which get rendered: for ``eval --video`` and ``compare``.

``cadelac eval --video N`` renders its first ``N`` episodes into ``EVAL_DIR/videos/
<episode>.mp4`` (:func:`render_episodes`); ``compare`` embeds every video it finds there in
its page, under the scenario's section, and renders side-by-side videos of chosen
controllers on the scenario's showcase episode (the episode its figures show,
:func:`cadelac.report.figures.showcase_episode`) into the report directory
(:class:`VideoPlan`).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cadelac.errors import ConfigError
from cadelac.io.paths import check_output_dir
from cadelac.report.figures import scenario_key, scenario_label, showcase_episode
from cadelac.report.render import (
    RenderSettings,
    VideoResult,
    episode_names,
    load_track,
    render_video,
    video_path,
)
from cadelac.results import EvalResults

VIDEO_DIR = "videos"
"""Folder of an eval output directory that holds its rollout videos."""
VIDEO_SUFFIXES = (".mp4", ".gif")


@dataclass(frozen=True)
class VideoFile:
    """A video for the page: its file, its scenario section and a caption."""

    path: Path
    scenario: str  # "pick-place (robot)"
    caption: str


@dataclass(frozen=True)
class VideoPlan:
    """The videos of a comparison.

    Attributes:
        side_by_side: controllers to render side by side (in this order) on each scenario's
            showcase episode; empty: none rendered.
        scenarios: only these scenarios get a side-by-side video (None: every scenario
            with all of ``side_by_side``).
        embed_eval_videos: embed the videos found in the eval directories.
        settings: size and frame rate of the rendered videos.
    """

    side_by_side: tuple[str, ...] = ()
    scenarios: tuple[str, ...] | None = None
    embed_eval_videos: bool = True
    settings: RenderSettings = field(default_factory=RenderSettings)

    def check(self, results: Sequence[EvalResults]) -> None:
        """Refuse controllers or scenarios the results do not hold.

        Raises:
            ConfigError: naming the unknown one and those compared.
        """
        if not self.side_by_side:
            return
        if len(self.side_by_side) < 2 or len(set(self.side_by_side)) != len(self.side_by_side):
            raise ConfigError(
                "--side-by-side needs two or more different controllers, e.g. nominal,cadelac; "
                f"got {','.join(self.side_by_side)}"
            )
        ctrls = sorted({r.controller for r in results})
        for c in self.side_by_side:
            if c not in ctrls:
                raise ConfigError(
                    f"--side-by-side: no results of controller {c!r}; compared: {', '.join(ctrls)}"
                )
        if self.scenarios is not None:
            known = sorted({r.scenario for r in results})
            for s in self.scenarios:
                if s not in known:
                    raise ConfigError(f"no results of scenario {s!r}; compared: {', '.join(known)}")


def eval_videos(eval_dir: Path) -> list[Path]:
    """The videos ``eval --video`` (or ``render``) left in ``eval_dir``, by name."""
    folder = eval_dir / VIDEO_DIR
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)


def report_videos(
    results: Sequence[EvalResults], out_dir: Path, plan: VideoPlan
) -> list[VideoFile]:
    """The page's videos: those of the eval directories and the side-by-side ones of
    ``plan``, rendered into ``out_dir``."""
    out: list[VideoFile] = []
    by_scn: dict[str, list[EvalResults]] = defaultdict(list)
    for r in results:
        by_scn[scenario_key(r)].append(r)
    for scn, rs in sorted(by_scn.items()):
        label = scenario_label(rs[0])
        if plan.side_by_side and (plan.scenarios is None or rs[0].scenario in plan.scenarios):
            chosen = {r.controller: r for r in rs if r.directory is not None}
            if all(c in chosen for c in plan.side_by_side):
                pick = [chosen[c] for c in plan.side_by_side]
                name = showcase_episode(pick)
                if name is not None:
                    tracks = [load_track(_directory(r), name) for r in pick]
                    target = out_dir / f"{scn}_{'_vs_'.join(plan.side_by_side)}.mp4"
                    res = render_video(tracks, target, plan.settings)
                    out.append(
                        VideoFile(
                            res.path,
                            label,
                            f"{' vs '.join(plan.side_by_side)} on episode {name}, side by "
                            "side (the logged joint angles replayed; reference path thin, "
                            "the path taken thick; the payload's size scales with its mass).",
                        )
                    )
        if plan.embed_eval_videos:
            for r in sorted(rs, key=lambda r: r.controller):
                if r.directory is None:
                    continue
                for p in eval_videos(r.directory):
                    out.append(VideoFile(p, label, f"{r.controller}, episode {p.stem}"))
    return out


def _directory(r: EvalResults) -> Path:
    assert r.directory is not None  # only results read from files are rendered
    return r.directory


def render_episodes(
    eval_dir: Path,
    count: int,
    settings: RenderSettings,
    *,
    on_video: Callable[[VideoResult], None] | None = None,
) -> list[VideoResult]:
    """Render the first ``count`` episodes of ``eval_dir`` into ``eval_dir/videos/``.

    Raises:
        ConfigError: ``count`` < 1, or not an eval output.
        RenderBackendError: no offscreen OpenGL.
    """
    if count < 1:
        raise ConfigError(f"--video must be >= 1 episode, got {count}")
    names = episode_names(eval_dir)[:count]
    folder = check_output_dir(eval_dir / VIDEO_DIR, "the video folder")
    done = []
    for name in names:
        target, _ = video_path(folder / f"{name}.mp4")
        res = render_video([load_track(eval_dir, name)], target, settings)
        done.append(res)
        if on_video is not None:
            on_video(res)
    return done
