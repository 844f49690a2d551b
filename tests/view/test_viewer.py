"""``aarmvs view`` in a real browser (headless Chromium through Playwright) on a reconstructed scene."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aarmvs.cli import main
from aarmvs.view.options import ViewOptions
from tests.support import ROOT, colour_codes

CHROMIUM = shutil.which("chromium-headless-shell") or "/usr/bin/chromium-headless-shell"
INSTALL_CHROMIUM = "apt-get install -y chromium-headless-shell"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _start_viewer(folder: Path, port: int, *flags: str, printed: list[str] | None = None) -> tuple[subprocess.Popen, str]:
    """``aarmvs view`` in a child process; returns it and the URL it printed (its lines until then go into
    ``printed``)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), PYTHONUNBUFFERED="1")
    process = subprocess.Popen([sys.executable, "-m", "aarmvs", "view", str(folder), "--port", str(port), *flags],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    deadline = time.monotonic() + 60
    for line in process.stdout:
        if printed is not None:
            printed.append(line.rstrip())
        match = re.search(r"(http://127\.0\.0\.1:\d+)", line)
        if match and line.startswith("viewer of"):
            return process, match.group(1)
        if time.monotonic() > deadline:
            break
    process.kill()
    raise AssertionError(f"the viewer printed no URL (exit {process.wait()})")


def _distinct_colours(png: bytes) -> tuple[int, float]:
    """Distinct colours of a screenshot and the share of pixels that are not the background."""
    import io

    from PIL import Image

    codes = colour_codes(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")))
    colours, counts = np.unique(codes, return_counts=True)
    return len(colours), 1.0 - counts.max() / len(codes)


def _browser_or_skip():
    """Playwright's sync API, or a skip naming what to install (viser, Playwright, headless Chromium)."""
    pytest.importorskip("viser", reason="pip install 'aarmvs[view]'")
    playwright = pytest.importorskip("playwright.sync_api", reason="pip install 'aarmvs[view]'")
    if not Path(CHROMIUM).is_file():
        pytest.skip(INSTALL_CHROMIUM)
    return playwright


@pytest.mark.slow
def test_the_page_shows_every_camera_and_point_in_chromium(fast_reconstruction, tmp_path: Path) -> None:
    playwright = _browser_or_skip()
    from aarmvs.io.ply import read_ply

    out = fast_reconstruction.output
    points = len(read_ply(out / "fused.ply"))
    cameras = len(list((out / "cams").glob("*_cam.txt")))
    process, url = _start_viewer(out, _free_port())
    try:
        assert url.startswith("http://127.0.0.1:")  # bound to this machine unless --host says otherwise
        with playwright.sync_playwright() as driver:
            first, browser, page = _first_points_frame(driver, url, PICTURE_VIEWPORT)
            page.wait_for_function(f"document.body.innerText.includes('shown: {points:,}')", timeout=60_000)
            page.wait_for_timeout(1500)  # the frustums' textures
            text = page.inner_text("body")
            canvas = _canvas_png(page)
            browser.close()
        assert f"cameras: {cameras}" in text and f"points: {points:,}" in text, text[:300]
        assert first.count == points  # fewer than --first-points: all of them in the first frame
        assert cameras == 5 and points > 10_000
        colours, covered = _distinct_colours(canvas)
        assert colours > 500 and covered > 0.05, (colours, covered)  # the cloud and textured frustums, not blank
    finally:
        process.send_signal(signal.SIGINT)
        try:
            rest = process.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            process.kill()
            raise
    assert process.returncode == 0 and "viewer stopped" in rest  # Ctrl-C stops it cleanly


def test_bad_folder_and_options_are_one_line_errors(tmp_path: Path, capsys) -> None:
    assert main(["view", str(tmp_path / "missing")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.count("\n") == 0 and "missing" in error and "does not exist" in error
    with pytest.raises(Exception, match="--port"):
        ViewOptions(port=0).validate()
    with pytest.raises(Exception, match="--max-points"):
        ViewOptions(max_points=0).validate()


def test_help_imports_no_viewer_mesh_or_colmap_library() -> None:
    code = "import sys; from aarmvs.cli import build_parser; build_parser(); " \
           "print(sorted(m for m in ('viser', 'open3d', 'pycolmap', 'playwright') if m in sys.modules))"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert printed.strip() == "[]"


@pytest.mark.slow
def test_selecting_a_camera_shows_its_maps_and_the_error_clouds_are_offered(fast_reconstruction) -> None:
    pytest.importorskip("viser", reason="pip install 'aarmvs[view]'")
    from aarmvs.view.server import IMAGE_COLOURS, open_viewer

    viewer = open_viewer(fast_reconstruction.output, ViewOptions(port=_free_port()))
    try:
        assert list(viewer.clouds) == [IMAGE_COLOURS, "error of the reconstruction", "error of the ground truth"]
        first_depth = viewer.images["depth"].image.copy()
        viewer.selected.value = "00000003"
        assert not np.array_equal(viewer.images["depth"].image, first_depth)
        assert [f.color for f in viewer.frustums].index((230, 80, 30)) == 3
        viewer.colouring.value = "error of the reconstruction"
        viewer.shown.value = 5000
        assert len(viewer.first_node.points) == 5000  # all of them in the shared subset (5,000 < first_points)
    finally:
        viewer.stop()
    scene_viewer = open_viewer(fast_reconstruction.scene, ViewOptions(port=_free_port()))
    try:  # a scene folder: its ground-truth points, and no maps to show
        assert viewer.total_points != scene_viewer.total_points > 0
        assert not scene_viewer.images["depth"].visible and scene_viewer.images["image"].visible
    finally:
        scene_viewer.stop()


@pytest.mark.slow
def test_a_run_over_some_reference_views_shows_them_and_says_what_is_skipped(fast_reconstruction,
                                                                            tmp_path: Path) -> None:
    pytest.importorskip("viser", reason="pip install 'aarmvs[view]'")
    from aarmvs.view.server import open_viewer

    folder = tmp_path / "ref_views"  # what `reconstruct --ref-views 1,3` leaves: files of views 1 and 3 only,
    shutil.copytree(fast_reconstruction.output, folder)  # beside the whole scene's pair.txt
    for view_id in (0, 2, 4):
        for path in folder.glob(f"*/{view_id:08d}[._]*"):
            path.unlink()
    printed: list[str] = []
    process, _ = _start_viewer(folder, _free_port(), printed=printed)
    process.send_signal(signal.SIGINT)
    rest = process.communicate(timeout=20)[0]
    assert process.returncode == 0 and "viewer stopped" in rest, printed + [rest]
    skipped = [line for line in printed if "skipped" in line]
    assert skipped == [f"{folder}: 3 of the views pair.txt names have no image in images/ (a run over some "
                       "reference views, --ref-views); skipped: 0, 2, 4"], printed
    assert any("(2 cameras," in line for line in printed), printed
    viewer = open_viewer(folder, ViewOptions(port=_free_port()))
    try:
        assert [view.id for view in viewer.views] == [1, 3] and len(viewer.frustums) == 2
        assert viewer.summary.content.endswith("3 views of pair.txt skipped (no image)")
        viewer.selected.value = "00000003"
        assert viewer.images["depth"].visible
    finally:
        viewer.stop()


#: The first frame's budget, and the share of it left to the viewer's page with a tiny cloud (viser's
#: scripts, SwiftShader's start, the frustums' textures) when the subset takes 2 s. Where other work slows
#: the machine down, that baseline page, loaded before and after the large one in the same run, takes
#: longer, and the budget grows by the same factor (the larger of its two times over BASELINE_BUDGET): the
#: one allowance. A page that drew the whole cloud at once takes tens of seconds longer than the baseline
#: (docs/viewing.md has the measurements).
FIRST_FRAME_BUDGET, BASELINE_BUDGET = 5.0, 3.0


#: The page's size where its first frame is timed (a window's size).
FIRST_FRAME_VIEWPORT = {"width": 960, "height": 640}
#: The page's size where only its picture is checked: reading the canvas back costs SwiftShader about
#: 8 us a pixel (measured: 5 to 7 CPU s at 960x640 with 82,000 points, 1 to 2 s at 480x320), and every
#: frame fills these pixels again.
PICTURE_VIEWPORT = {"width": 480, "height": 320}


def _first_points_frame(driver, url: str, viewport: dict[str, int] = FIRST_FRAME_VIEWPORT):
    """Opens ``url`` in a fresh browser (no compiled shader carries over) and waits for its first frame with
    points; returns when that was (:class:`PointsDraw`, seconds from navigation), the browser and the page.

    Every points draw is waited for (the first one is either way, which is the time measured): otherwise the
    page issues frames far faster than SwiftShader draws them, and the ones queued behind are drawn later,
    each with every point the page holds, and the canvas read and the browser's close wait for them
    (measured on 2 shared cores of an AMD EPYC, Zen 1: the large cloud's test took 70 to 114 CPU s without
    the wait, 43 to 46 CPU s with it)."""
    from aarmvs.view.page_timing import read_page_timing, timing_script

    browser = driver.chromium.launch(executable_path=CHROMIUM,
                                     args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
    page = browser.new_page(viewport=viewport)
    page.add_init_script(timing_script(every_draw=True))
    page.goto(url)
    page.wait_for_function("window.__aarmvsTiming.points.length > 0", timeout=90_000)
    return read_page_timing(page).first_points, browser, page


def _canvas_png(page) -> bytes:
    """The viewer's canvas as drawn (its drawing buffer is preserved), without waiting for a new frame as a
    screenshot does, which takes a while when each frame draws a million points in software."""
    import base64

    data_url = page.evaluate("[...document.querySelectorAll('canvas')]"
                             ".sort((a, b) => b.width * b.height - a.width * a.height)[0].toDataURL('image/png')")
    return base64.b64decode(data_url.split(",", 1)[1])


def _baseline(driver, url: str) -> float:
    first, browser, _ = _first_points_frame(driver, url)
    browser.close()
    return first.done


#: The page's size while the rest of the large cloud arrives: every frame draws all the points it holds in
#: software, so a small page costs a fraction of the 960x640 one; the first frame is measured at full size.
REFINING_VIEWPORT = {"width": 240, "height": 160}
#: The large cloud: six times the 100,000 points a page gets at once, so that the subset's points are drawn
#: at their largest enlargement (twice their size, as for any cloud of 400,000 points or more) and its first
#: frame is the one a cloud of millions gets (the same 100,000 points, the same 1.5 MB message); the rest
#: arrive in three chunks, the last one short. Every frame after the first draws all the points the page
#: holds, so the cloud's size is what the rest costs (measured as above: 1.5 M points in 7 chunks, 85 CPU s).
LARGE_CLOUD = 600_000


@pytest.mark.slow
def test_a_large_cloud_shows_a_subset_at_once_and_then_all_of_it(fast_reconstruction, tmp_path: Path) -> None:
    playwright = _browser_or_skip()
    from aarmvs.io.ply import read_ply, write_ply
    from aarmvs.view.server import open_viewer

    folder = tmp_path / "large"
    shutil.copytree(fast_reconstruction.output, folder, ignore=shutil.ignore_patterns("fused.ply", "evaluation"))
    cloud = read_ply(fast_reconstruction.output / "fused.ply")
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(cloud), LARGE_CLOUD)
    spacing = float(np.ptp(cloud.points, axis=0).max()) * 1e-3
    points = cloud.points[picks] + rng.normal(0, spacing, (len(picks), 3)).astype(np.float32)
    write_ply(folder / "fused.ply", points, colors=cloud.colors[picks])
    # Both viewers serve from this process (the page's timing is the subject, not the command's process).
    large = open_viewer(folder, ViewOptions(port=_free_port()))
    tiny = open_viewer(folder, ViewOptions(port=_free_port(), max_points=2000))
    try:
        with playwright.sync_playwright() as driver:
            before = _baseline(driver, tiny.url)
            first, browser, page = _first_points_frame(driver, large.url)
            colours, covered = _distinct_colours(_canvas_png(page))
            page.set_viewport_size(REFINING_VIEWPORT)
            page.wait_for_function(f"document.body.innerText.includes('shown: {LARGE_CLOUD:,}')", timeout=120_000,
                                   polling=250)
            text = page.inner_text("body")
            browser.close()
            # The baseline after the large page can only raise the allowance: it is loaded only where the
            # first frame is over the budget that the baseline before allows.
            slowdown = max(1.0, before / BASELINE_BUDGET)
            after = _baseline(driver, tiny.url) if first.done > FIRST_FRAME_BUDGET * slowdown else None
        slowdown = max(slowdown, (after or 0.0) / BASELINE_BUDGET)
        assert first.count == ViewOptions().first_points  # the subset, not the whole cloud
        assert first.done <= FIRST_FRAME_BUDGET * slowdown, (first, before, after)
        assert colours > 500 and covered > 0.05, (colours, covered)  # the points are in the picture
        assert f"points: {LARGE_CLOUD:,}" in text and f"shown: {LARGE_CLOUD:,}" in text, text[:300]  # then all
    finally:
        large.stop()
        tiny.stop()


def test_the_background_stands_apart_from_the_points_and_frustums_from_each_other() -> None:
    pytest.importorskip("scipy")
    from aarmvs.view.server import BACKGROUNDS, contrasting_background, frustum_scale

    white_table = np.full((1000, 3), 245, np.uint8)
    dark = np.full((1000, 3), 15, np.uint8)
    assert contrasting_background(white_table) == BACKGROUNDS[0]
    assert contrasting_background(dark) == BACKGROUNDS[2]
    assert contrasting_background(np.concatenate([white_table, dark])) == BACKGROUNDS[1]  # a table and black
    arc = np.stack([np.cos(np.linspace(0, 1, 10)), np.sin(np.linspace(0, 1, 10)), np.zeros(10)], axis=1) * 600.0
    spacing = float(np.linalg.norm(arc[1] - arc[0]))
    assert frustum_scale(10_000.0, arc, 0.03) == pytest.approx(0.5 * spacing)  # 300 would overlap neighbours
    assert frustum_scale(100.0, arc, 0.03) == pytest.approx(3.0)
