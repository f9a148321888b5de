"""``report.html`` in a real headless Chromium: the tables show, the images and the video load.

``make test`` installs Debian's ``chromium`` when it is missing and sets
``CADELAC_REQUIRE_BROWSER=1``, so there a missing browser fails this test; a bare ``pytest``
without Chromium skips it with the reason.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from cadelac.compare import compare
from cadelac.report.render import RenderSettings
from cadelac.report.videos import VideoPlan

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _browser_or_skip() -> None:
    missing = [
        what
        for what, ok in (
            (CHROMIUM, Path(CHROMIUM).is_file()),
            ("the playwright package", _has_playwright()),
        )
        if not ok
    ]
    if missing:
        why = f"needs {' and '.join(missing)} (make test installs them)"
        if os.environ.get("CADELAC_REQUIRE_BROWSER") == "1":
            pytest.fail(why)
        pytest.skip(why)


def _has_playwright() -> bool:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module")
def page_file(pick_place_evals: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("page")
    plan = VideoPlan(
        side_by_side=("nominal", "lqr"),
        settings=RenderSettings(width=160, height=120, fps=10, max_seconds=2.0),
    )
    compare([pick_place_evals["nominal"], pick_place_evals["lqr"]], out, videos=plan)
    return out / "report.html"


def test_the_page_is_self_contained(page_file: Path, tmp_path: Path) -> None:
    text = page_file.read_text()
    # Nothing it shows lives outside the file.
    assert 'src="data:image/png;base64,' in text and 'src="data:video/mp4;base64,' in text
    for ref in ('src="http', "src='http", 'href="http', "<script", "<link"):
        assert ref not in text
    # It survives being moved away from the report directory.
    alone = tmp_path / "moved.html"
    shutil.copy(page_file, alone)
    assert alone.stat().st_size == page_file.stat().st_size


def test_chromium_shows_tables_images_and_the_video(page_file: Path, tmp_path: Path) -> None:
    _browser_or_skip()
    from playwright.sync_api import sync_playwright

    profile = tmp_path / "profile"
    profile.mkdir()
    shot = tmp_path / "page.png"
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=ARGS
        )
        try:
            page = ctx.new_page()
            # Offline: any request that leaves the file is a failure of self-containment.
            requests: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(page_file.as_uri(), wait_until="load")
            tables = page.evaluate(
                "[...document.querySelectorAll('table.results')]"
                ".map(t => [t.rows.length, t.getBoundingClientRect().height])"
            )
            images = page.evaluate(
                "[...document.images].map(i => [i.complete, i.naturalWidth, i.naturalHeight])"
            )
            page.wait_for_function(
                "[...document.querySelectorAll('video')].every(v => v.readyState >= 1)",
                timeout=20_000,
            )
            videos = page.evaluate(
                "[...document.querySelectorAll('video')].map(v => [v.duration, v.videoWidth])"
            )
            headings = page.evaluate(
                "[...document.querySelectorAll('section.scenario h2')].map(h => h.textContent)"
            )
            page.screenshot(path=str(shot), full_page=True)
        finally:
            ctx.close()
    assert headings == ["pick-place (direct)"]
    # episodes, residual, position, velocity, timing and EE reduction tables, each with a row
    # per controller under the header, laid out with a height.
    assert len(tables) == 6 and all(rows >= 3 and h > 0 for rows, h in tables), tables
    # Every figure of the page (EE paths and error boxplots here: neither controller predicts
    # a residual) decoded to a real size.
    assert len(images) == page_file.read_text().count("<img ") >= 2
    assert all(ok and w > 0 and h > 0 for ok, w, h in images), images
    # The side-by-side video: 2 s at 10 fps, two 160 px tiles.
    assert len(videos) == 1
    duration, width = videos[0]
    assert duration == pytest.approx(2.1, abs=0.15) and width == 320
    assert all(u.startswith(("file:", "data:")) for u in requests), requests
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
