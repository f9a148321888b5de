"""Rollout videos from ``cadelac eval`` logs: the logged ``q`` replayed, nothing re-run.

For each video frame at time ``t_f = i / fps`` the joint angles are interpolated linearly
between the logged samples (the control rate, 50 Hz by default), the arm is posed with
``mj_kinematics`` (:mod:`cadelac.report.scene`: the URDF's meshes) and drawn offscreen
(:mod:`cadelac.report.gl`). Drawn with it:

* the payload, a sphere whose volume scales with the logged mass ``payload_mass_t`` at
  ``t_f``, at its centre of mass in the end-effector frame; it appears at a pick and
  vanishes at a drop, when the simulator changed it;
* the reference end-effector path ``ee_ref`` as a thin trail, and the path the
  end-effector actually took up to ``t_f`` (``ee_pos``) as a thicker one;
* a caption: controller, episode, time and payload mass.

Several logs of one episode (one per controller) render side by side in one video, one
tile each, on one clock; a tile whose episode ended earlier (it diverged) holds its last
frame. Videos are H.264 MP4 through imageio-ffmpeg (``yuv420p``: any browser plays it), or
an animated GIF (half size, at most 15 fps) when the output ends in ``.gif`` or
imageio-ffmpeg is missing.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from cadelac.config import bounded, check_fields
from cadelac.errors import CadelacError, ConfigError
from cadelac.io import EpisodeRecord, open_dataset
from cadelac.io.atomic import atomic_path, write_errors
from cadelac.report.gl import gl_context
from cadelac.report.scene import RobotScene, build_scene, payload_radius
from cadelac.robot import get_robot

LOG_FILE = "episodes.h5"
RESULTS_FILE = "eval_results.json"
TRAIL_SEGMENTS = 200
"""Segments of the reference trail (drawn once per frame: the cost is per segment)."""
GIF_MAX_FPS = 15


@dataclass(frozen=True)
class RenderSettings:
    """Video settings.

    Attributes:
        width, height: size of one tile [px] (side by side: ``n`` tiles wide).
        fps: frames per second of the video (the log is resampled to it).
        max_seconds: render at most this much of each episode [s] (None: all of it).
    """

    width: int = bounded(640, ge=64, le=3840)
    height: int = bounded(480, ge=64, le=2160)
    fps: int = bounded(30, ge=1, le=120)
    max_seconds: float | None = bounded(None, gt=0.0, le=3600.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Track:
    """One controller's log of one episode, as a tile draws it."""

    label: str  # the controller
    robot: str
    episode: EpisodeRecord


def _eval_files(eval_dir: Path) -> tuple[dict[str, Any], Path]:
    if not eval_dir.is_dir():
        raise ConfigError(f"{eval_dir}: not a directory (give a `cadelac eval` output)")
    log = eval_dir / LOG_FILE
    res = eval_dir / RESULTS_FILE
    if not log.is_file() or not res.is_file():
        missing = LOG_FILE if not log.is_file() else RESULTS_FILE
        raise ConfigError(f"{eval_dir}: no {missing} (is it a finished `cadelac eval` output?)")
    try:
        meta = json.loads(res.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{res}: cannot read it ({exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("robot"), str):
        raise ConfigError(f"{res}: not a cadelac eval results file (no 'robot')")
    return meta, log


def episode_names(eval_dir: Path) -> tuple[str, ...]:
    """The episodes logged in ``eval_dir`` (in the log's order)."""
    _, log = _eval_files(eval_dir)
    with open_dataset(log) as ds:
        return tuple(ds.episode_names)


def load_track(eval_dir: Path, episode: str | None = None) -> Track:
    """The log of ``episode`` (default: the first) in the ``cadelac eval`` output ``eval_dir``.

    Raises:
        ConfigError: not an eval output, or no such episode (the known ones are listed).
    """
    meta, log = _eval_files(eval_dir)
    with open_dataset(log) as ds:
        names = ds.episode_names
        if not names:
            raise ConfigError(f"{log}: holds no episode")
        name = episode or names[0]
        if name not in names:
            shown = ", ".join(names[:8]) + (
                f", ... ({len(names)} in all)" if len(names) > 8 else ""
            )
            raise ConfigError(f"{eval_dir}: no episode {name!r}; logged: {shown}")
        ep = ds.episode(name, dtype=np.float64)
    for key in ("ee_ref", "ee_pos", "payload_mass_t"):
        if key not in ep.extra_arrays:
            raise ConfigError(f"{log}: episode {name} lacks '{key}'; is it a `cadelac eval` log?")
    label = str(meta.get("controller") or ep.extra_attrs.get("policy") or eval_dir.name)
    return Track(label=label, robot=str(meta["robot"]), episode=ep)


def payload_com_at(ep: EpisodeRecord, t: float) -> np.ndarray:
    """The payload's centre of mass [m, EE frame] at ``t``: the last event's before ``t``
    (``event_coms``, logged since the report work) or the episode's ``payload_com``."""
    times = np.atleast_1d(np.asarray(ep.extra_attrs.get("event_times", np.zeros(0)), float))
    coms = np.asarray(ep.extra_attrs.get("event_coms", np.zeros((0, 3))), float).reshape(-1, 3)
    if coms.shape[0] == times.size and times.size:
        k = int(np.searchsorted(times, t + 1e-9, side="right")) - 1
        if k >= 0:
            return coms[k]
    return np.asarray(ep.payload_com, dtype=float)


class TileRenderer:
    """Draws frames of one robot's scene offscreen (one GL context, reused per frame)."""

    def __init__(self, scene: RobotScene, width: int, height: int) -> None:
        self.scene, self.width, self.height = scene, width, height
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.ctx = gl_context(width, height)
        self.con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scn = mujoco.MjvScene(self.model, maxgeom=self.model.ngeom + 2 * TRAIL_SEGMENTS + 64)
        self.opt = mujoco.MjvOption()
        self.pert = mujoco.MjvPerturb()
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.azimuth, self.cam.elevation = 1.9, 150.0, -22.0
        self.cam.lookat[:] = (0.3, 0.0, 0.4)
        self.viewport = mujoco.MjrRect(0, 0, width, height)
        self.rgb = np.zeros((height, width, 3), dtype=np.uint8)

    def aim(self, points: np.ndarray) -> None:
        """Look at the middle of the arm base and ``points`` (the reference path)."""
        centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        self.cam.lookat[:] = 0.6 * centre + 0.4 * np.array([0.0, 0.0, 0.45])
        span = float(np.max(points.max(axis=0) - points.min(axis=0)))
        self.cam.distance = 1.05 + 0.8 * span

    def _polyline(self, pts: np.ndarray, width: float, rgba: Sequence[float]) -> None:
        for a, b in itertools.pairwise(pts):
            if self.scn.ngeom >= self.scn.maxgeom:
                return
            if float(np.linalg.norm(b - a)) < 1e-6:
                continue
            g = self.scn.geoms[self.scn.ngeom]
            mujoco.mjv_initGeom(
                g,
                mujoco.mjtGeom.mjGEOM_LINE,
                np.zeros(3),
                np.zeros(3),
                np.zeros(9),
                np.asarray(rgba, dtype=np.float32),
            )
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, a, b)
            self.scn.ngeom += 1

    def frame(
        self,
        q: np.ndarray,
        mass: float,
        com: np.ndarray,
        reference: np.ndarray,
        travelled: np.ndarray,
        caption: str,
    ) -> np.ndarray:
        """One frame (height, width, 3) uint8 of the arm at ``q`` [rad]."""
        m, d, sc = self.model, self.data, self.scene
        # Side by side with another robot, that robot's context was current last.
        self.ctx.make_current()
        d.qpos[: sc.nq] = q
        r = payload_radius(mass)
        gid = sc.payload_geom
        m.geom_size[gid, 0] = max(r, 1e-4)
        m.geom_rgba[gid, 3] = 1.0 if mass > 0.0 else 0.0
        m.geom_pos[gid] = com
        mujoco.mj_kinematics(m, d)
        mujoco.mjv_updateScene(
            m, d, self.opt, self.pert, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scn
        )
        self._polyline(reference, 2.0, (0.1, 0.75, 0.95, 0.8))
        self._polyline(travelled, 4.0, (0.95, 0.6, 0.1, 1.0))
        mujoco.mjr_render(self.viewport, self.scn, self.con)
        mujoco.mjr_overlay(
            mujoco.mjtFont.mjFONT_NORMAL,
            mujoco.mjtGridPos.mjGRID_TOPLEFT,
            self.viewport,
            caption,
            "",
            self.con,
        )
        mujoco.mjr_readPixels(self.rgb, None, self.viewport, self.con)
        return np.flipud(self.rgb).copy()

    def close(self) -> None:
        self.con.free()
        self.ctx.free()


def _sampled(points: np.ndarray, n: int) -> np.ndarray:
    if points.shape[0] <= n + 1:
        return points
    idx = np.linspace(0, points.shape[0] - 1, n + 1).round().astype(int)
    return points[idx]


def frames(tracks: Sequence[Track], settings: RenderSettings) -> Iterator[np.ndarray]:
    """The video's frames: the tracks' tiles side by side on one clock."""
    if not tracks:
        raise ConfigError("nothing to render: no episode given")
    w, h = settings.width, settings.height
    t_end = max(float(tr.episode.t[-1]) for tr in tracks)
    t0 = min(float(tr.episode.t[0]) for tr in tracks)
    if settings.max_seconds is not None:
        t_end = min(t_end, t0 + settings.max_seconds)
    n_frames = max(1, int(np.floor((t_end - t0) * settings.fps)) + 1)
    scenes: dict[str, RobotScene] = {}
    renderers: list[TileRenderer] = []
    try:
        for tr in tracks:
            if tr.robot not in scenes:
                scenes[tr.robot] = build_scene(get_robot(tr.robot), w, h)
        # One context per robot model: the tiles of one robot share it.
        by_robot: dict[str, TileRenderer] = {}
        for tr in tracks:
            if tr.robot not in by_robot:
                by_robot[tr.robot] = TileRenderer(scenes[tr.robot], w, h)
                renderers.append(by_robot[tr.robot])
        ref_all = np.concatenate([tr.episode.extra_arrays["ee_ref"] for tr in tracks])
        for rr in renderers:
            rr.aim(ref_all)
        refs = [_sampled(tr.episode.extra_arrays["ee_ref"], TRAIL_SEGMENTS) for tr in tracks]
        for i in range(n_frames):
            tf = t0 + i / settings.fps
            tiles = []
            for tr, ref in zip(tracks, refs, strict=True):
                ep = tr.episode
                te = min(tf, float(ep.t[-1]))
                q = np.array([np.interp(te, ep.t, ep.q[:, j]) for j in range(ep.nq)])
                k = int(np.searchsorted(ep.t, te, side="right"))
                mass = float(ep.extra_arrays["payload_mass_t"][max(k - 1, 0)])
                travelled = _sampled(ep.extra_arrays["ee_pos"][: max(k, 1)], TRAIL_SEGMENTS)
                ended = (
                    " (diverged)" if tf > float(ep.t[-1]) and ep.extra_attrs.get("diverged") else ""
                )
                caption = f"{tr.label}{ended}   {ep.name}   t = {te:5.2f} s   payload {mass:.1f} kg"
                tiles.append(
                    by_robot[tr.robot].frame(
                        q, mass, payload_com_at(ep, te), ref, travelled, caption
                    )
                )
            yield np.concatenate(tiles, axis=1) if len(tiles) > 1 else tiles[0]
    finally:
        for rr in renderers:
            rr.close()


def _ffmpeg() -> Any | None:
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    return imageio_ffmpeg


def _write_mp4(path: Path, stream: Iterator[np.ndarray], fps: int, ffmpeg: Any) -> int:
    first = next(stream)
    h, w = first.shape[:2]
    writer = ffmpeg.write_frames(
        str(path),
        (w, h),
        fps=fps,
        codec="libx264",
        pix_fmt_out="yuv420p",
        quality=None,
        bitrate=None,
        macro_block_size=2,
        output_params=["-f", "mp4", "-preset", "veryfast", "-crf", "26", "-movflags", "+faststart"],
        ffmpeg_log_level="quiet",
    )
    writer.send(None)
    n = 0
    try:
        writer.send(np.ascontiguousarray(first))
        n += 1
        for img in stream:
            writer.send(np.ascontiguousarray(img))
            n += 1
    finally:
        writer.close()
    return n


def _write_gif(path: Path, stream: Iterator[np.ndarray], fps: int) -> int:
    from PIL import Image

    step = max(1, int(np.ceil(fps / GIF_MAX_FPS)))
    images = [Image.fromarray(img[::2, ::2]) for i, img in enumerate(stream) if i % step == 0]
    images[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=round(1000 * step / fps),
        loop=0,
    )
    return len(images)


@dataclass(frozen=True)
class VideoResult:
    path: Path
    frames: int
    seconds: float  # video length [s]
    format: str  # "mp4" or "gif"


def video_path(out: Path) -> tuple[Path, str]:
    """The file and format to write for a requested ``out``: a ``.gif`` stays GIF; anything
    else is MP4, or its ``.gif`` sibling when imageio-ffmpeg is missing."""
    if out.suffix.lower() == ".gif":
        return out, "gif"
    if _ffmpeg() is None:
        return out.with_suffix(".gif"), "gif"
    return out, "mp4"


def render_video(tracks: Sequence[Track], out: Path, settings: RenderSettings) -> VideoResult:
    """Render ``tracks`` (side by side when several) into ``out``, replaced atomically.

    Raises:
        ConfigError: tracks of different episodes.
        RenderBackendError: no offscreen OpenGL (naming the package to install).
        CadelacError: ``out`` cannot be written.
    """
    names = {tr.episode.name for tr in tracks}
    if len(names) > 1:
        raise ConfigError(
            f"side by side needs one episode in every log, got {', '.join(sorted(names))}"
        )
    path, fmt = video_path(out)
    stream = frames(tracks, settings)
    hint = "free space or choose another --out"
    with write_errors(path, hint=hint, error=CadelacError):
        path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, hint=hint, error=CadelacError) as tmp:
        if fmt == "mp4":
            try:
                n = _write_mp4(tmp, stream, settings.fps, _ffmpeg())
            except OSError as exc:
                # ffmpeg's own complaint spans lines; the OS error says what failed.
                raise OSError(exc.errno, (exc.strerror or str(exc)).splitlines()[0]) from None
            fps = float(settings.fps)
        else:
            n = _write_gif(tmp, stream, settings.fps)
            fps = settings.fps / max(1, int(np.ceil(settings.fps / GIF_MAX_FPS)))
    return VideoResult(path, n, n / fps, fmt)
