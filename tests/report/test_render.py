"""Rollout videos: the logged motion replayed offscreen, the payload, the trails, the files."""

from __future__ import annotations

import ctypes.util
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from typer.testing import CliRunner

from cadelac.errors import ConfigError
from cadelac.report.gl import RenderBackendError, gl_context
from cadelac.report.render import (
    RenderSettings,
    TileRenderer,
    load_track,
    payload_com_at,
    render_video,
)
from cadelac.report.scene import build_scene, payload_radius
from cadelac.robot import get_robot
from cadelac_cli.main import app

runner = CliRunner()
W, H = 160, 120


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "1000")


@pytest.fixture(scope="module")
def tile() -> TileRenderer:
    r = TileRenderer(build_scene(get_robot("panda"), W, H), W, H)
    yield r
    r.close()


def test_payload_size_scales_with_its_mass() -> None:
    # Constant density: the volume is proportional to the mass.
    assert payload_radius(0.0) == 0.0
    assert payload_radius(8.0) == pytest.approx(2.0 * payload_radius(1.0))
    assert payload_radius(1.0) == pytest.approx((3.0 / (4.0 * np.pi * 1000.0)) ** (1 / 3))


def test_the_scene_poses_the_meshes_where_the_nominal_model_has_the_links(
    tile: TileRenderer, panda_nominal: object
) -> None:
    import mujoco

    from cadelac.robot.nominal import NominalModel

    assert isinstance(panda_nominal, NominalModel)
    m, d = tile.model, tile.data
    assert m.nmesh >= 10  # the URDF's visual meshes, not primitives
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.4, 1.6, -0.3])
    d.qpos[:7] = q
    mujoco.mj_kinematics(m, d)
    pose = panda_nominal.ee_pose(q)
    np.testing.assert_allclose(d.xpos[tile.scene.payload_body], pose.position, atol=1e-9)
    np.testing.assert_allclose(
        d.xmat[tile.scene.payload_body].reshape(3, 3), pose.rotation, atol=1e-9
    )


def _frame(tile: TileRenderer, q: np.ndarray, mass: float, ref: np.ndarray) -> np.ndarray:
    return tile.frame(q, mass, np.array([0.0, 0.0, 0.15]), ref, ref[:1], "test").astype(int)


def test_the_payload_appears_with_mass_and_the_trail_is_drawn(tile: TileRenderer) -> None:
    q = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8])
    tile.aim(np.array([[0.3, -0.2, 0.3], [0.5, 0.2, 0.6]]))
    none = np.zeros((1, 3))
    empty = _frame(tile, q, 0.0, none)
    light = _frame(tile, q, 1.0, none)
    heavy = _frame(tile, q, 4.0, none)
    changed_light = np.any(light != empty, axis=2).sum()
    changed_heavy = np.any(heavy != empty, axis=2).sum()
    assert changed_light > 20  # the sphere shows
    assert changed_heavy > 1.8 * changed_light  # and grows with the mass (area ~ m^(2/3))
    # The payload is drawn in its colour (orange: red above blue).
    diff = np.any(heavy != empty, axis=2)
    assert heavy[diff][:, 0].mean() > heavy[diff][:, 2].mean() + 30
    # A reference trail across the view changes pixels along it.
    trail = np.linspace([0.2, -0.4, 0.9], [0.6, 0.4, 0.9], 50)
    with_trail = _frame(tile, q, 0.0, trail)
    assert np.any(with_trail != empty, axis=2).sum() > 30
    # Another pose moves the arm.
    moved = _frame(tile, q + np.array([1.0, 0.3, 0, 0, 0, 0, 0]), 0.0, none)
    assert np.any(moved != empty, axis=2).sum() > 100


def test_payload_position_follows_the_events(pick_place_evals: dict[str, Path]) -> None:
    ep = load_track(pick_place_evals["lqr"]).episode
    np.testing.assert_allclose(payload_com_at(ep, 1.0), ep.payload_com)
    np.testing.assert_allclose(payload_com_at(ep, 5.5), [0.0, 0.0, 0.15])  # picked at 5 s
    mass = ep.extra_arrays["payload_mass_t"]
    assert mass[ep.t < 5.0].max() == 0.0 and mass[ep.t >= 5.0].min() == 3.0


def test_mp4_side_by_side_and_gif(pick_place_evals: dict[str, Path], tmp_path: Path) -> None:
    a = load_track(pick_place_evals["nominal"])
    b = load_track(pick_place_evals["lqr"])
    settings = RenderSettings(width=W, height=H, fps=10, max_seconds=1.0)
    res = render_video([a, b], tmp_path / "v.mp4", settings)
    assert res.format == "mp4" and res.frames == 11
    data = (tmp_path / "v.mp4").read_bytes()
    assert data[4:8] == b"ftyp"
    frames = iio.imread(tmp_path / "v.mp4")  # decodes: a real H.264 stream
    assert frames.shape == (11, H, 2 * W, 3)
    assert not list(tmp_path.glob("*.tmp-*"))  # written through a temporary file
    gif = render_video([a], tmp_path / "v.gif", settings)
    assert gif.format == "gif" and (tmp_path / "v.gif").read_bytes()[:6] == b"GIF89a"
    assert iio.imread(tmp_path / "v.gif").shape[1:3] == (H // 2, W // 2)
    with pytest.raises(ConfigError, match="one episode"):
        other = load_track(pick_place_evals["lqr"])
        object.__setattr__(other, "episode", _renamed(other.episode))
        render_video([a, other], tmp_path / "x.mp4", settings)


def _renamed(ep: object) -> object:
    import dataclasses

    return dataclasses.replace(ep, traj_id=5)  # type: ignore[type-var]


def test_cli_render_and_its_bad_input(pick_place_evals: dict[str, Path], tmp_path: Path) -> None:
    # A copy: the default output goes into the eval directory, which other tests compare.
    d = tmp_path / "lqr"
    shutil.copytree(pick_place_evals["lqr"], d)
    r = runner.invoke(
        app,
        ["render", str(d), "--seconds", "0.5", "--width", "96", "--height", "64", "--fps", "10"],
    )
    assert r.exit_code == 0, r.output
    assert (d / "videos" / "e001_t000.mp4").is_file()
    cases = [
        ([str(tmp_path / "nothing")], "not a directory"),
        ([str(tmp_path)], "no episodes.h5"),
        ([str(d), "--episode", "e009_t000"], "no episode 'e009_t000'; logged: e001_t000"),
        ([str(d), "--out", str(d / "eval_results.json" / "v.mp4")], "is a file, not a directory"),
        ([str(d), "--fps", "0"], "fps must be >= 1"),
        ([str(d), "--seconds", "nan"], "max_seconds"),
    ]
    for args, message in cases:
        r = runner.invoke(app, ["render", *args])
        assert r.exit_code == 2, (args, r.output)
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, r.output)


def test_no_gl_backend_names_the_package(
    pick_place_evals: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    real = ctypes.util.find_library
    monkeypatch.setattr(
        ctypes.util, "find_library", lambda n: None if n in ("EGL", "OSMesa") else real(n)
    )
    with pytest.raises(RenderBackendError, match="apt-get install libegl1 libegl-mesa0"):
        gl_context(16, 16)
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    with pytest.raises(RenderBackendError, match="libosmesa6"):
        gl_context(16, 16)
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    with pytest.raises(RenderBackendError, match="without a display"):
        gl_context(16, 16)
    monkeypatch.delenv("MUJOCO_GL")
    r = runner.invoke(app, ["render", str(pick_place_evals["lqr"]), "--out", "/tmp/x.mp4"])
    assert r.exit_code == 2
    assert r.output.count("\n") == 1 and "install libegl1" in r.output, r.output


def test_eval_video_renders_the_first_episodes(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    args = ["eval", "--controller", "lqr", "--scenario", "chirp", "--envs", "2", "--trajs", "1"]
    args += ["--duration", "0.5", "--out", str(out)]
    r = runner.invoke(app, [*args, "--video", "1"])
    assert r.exit_code == 0, r.output
    assert [p.name for p in (out / "videos").iterdir()] == ["e001_t000.mp4"]
    assert f"video: {out / 'videos' / 'e001_t000.mp4'}" in r.output
    # Frames of the whole episode (samples at 0 .. 0.48 s; at 30 fps: 15), 640x480.
    assert iio.imread(out / "videos" / "e001_t000.mp4").shape == (15, 480, 640, 3)
    bad = runner.invoke(app, [*args, "--video", "-1", "--force"])
    assert bad.exit_code == 2 and "--video must be >= 0" in bad.output


def test_meshes_are_simplified_within_the_grid() -> None:
    from cadelac.report.collada import MeshPart
    from cadelac.report.scene import simplified

    # A finely tessellated unit sphere (radius 5 cm, ~20 k triangles).
    n = 100
    th, ph = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, n), indexing="ij")
    v = 0.05 * np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    idx = np.arange(n * n).reshape(n, n)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    part = MeshPart(v.reshape(-1, 3).astype(np.float32), faces.astype(np.int32), (1, 1, 1, 1))
    small = simplified(part, 0.005)
    assert small.faces.shape[0] < 0.3 * part.faces.shape[0]
    radii = np.linalg.norm(small.vertices, axis=1)
    assert np.all(np.abs(radii - 0.05) < 0.005)  # the shape within the grid cell
    assert small.faces.max() < small.vertices.shape[0]
    # A part smaller than one cell stays as it was.
    tiny = MeshPart(part.vertices * 1e-3 + 0.0025, part.faces, part.rgba)
    assert simplified(tiny, 0.005) is tiny
