"""Where the time to a large cloud's first frame in ``aarmvs view`` goes, in headless Chromium.

Run: ``.venv/bin/python benchmarks/bench_viewer.py [--points 1500000]`` (needs viser, Playwright and
``chromium-headless-shell``). A generated scene (``aarmvs synth``, 5 views at 160x128) gets a cloud of
``--points`` points resampled from its ground truth with 0.1 % noise, then:

1. the server's work before it listens: reading the PLY and shuffling it, and the rest of the viewer
   (contrast, frustum textures, map previews, viser's start);
2. what a page receives: the shared subset's and each chunk's message size;
3. the page in a fresh browser each (SwiftShader WebGL, 960x640): from navigation to its first WebGL frame
   and to its first frame with points (timed by ``aarmvs.view.page_timing``), for the viewer with a tiny
   cloud (``--max-points 2000``: the page's own cost), with the defaults (the subset first), and with the
   whole cloud at once (``--first-points`` = all); then, with the defaults, each frame's cost of drawing
   the points as the chunks arrive (every points draw waited for).

Every line carries the CPU model; the load average says how busy the machine was.
"""

from __future__ import annotations

import argparse
import os
import socket
import tempfile
import time
from pathlib import Path

from common import Stopwatch, machine_line

CHROMIUM = "/usr/bin/chromium-headless-shell"


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def make_scene(root: Path, points: int) -> Path:
    """A generated scene whose ground-truth cloud is replaced by ``points`` resampled points."""
    import numpy as np

    from aarmvs.cli import main
    from aarmvs.io.ply import read_ply, write_ply

    scene = root / "scene"
    assert main(["synth", str(scene), "--views", "5", "--size", "160x128"]) == 0
    path = scene / "gt" / "points.ply"
    cloud = read_ply(path)
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(cloud), points)
    noise = rng.normal(0, float(np.ptp(cloud.points, axis=0).max()) * 1e-3, (points, 3)).astype(np.float32)
    colors = cloud.colors[picks] if cloud.colors is not None else None
    write_ply(path, cloud.points[picks] + noise, colors=colors)
    return scene


def load() -> str:
    return f"load average {os.getloadavg()[0]:.1f}"


def time_page(driver, viewer, every_draw: bool = False, until_complete: bool = False):
    """A fresh browser's timing of the viewer's page (waiting for the whole cloud with ``until_complete``)."""
    from aarmvs.view.page_timing import read_page_timing, timing_script

    browser = driver.chromium.launch(executable_path=CHROMIUM,
                                     args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
    try:
        page = browser.new_page(viewport={"width": 960, "height": 640})
        page.add_init_script(timing_script(every_draw))
        page.goto(viewer.url)
        page.wait_for_function("window.__aarmvsTiming.points.length > 0", timeout=180_000)
        if until_complete:
            page.wait_for_function("document.body.innerText.includes('shown: ') && "
                                   "!document.body.innerText.includes('adding the rest')", timeout=600_000)
            page.wait_for_timeout(3000)  # the last chunk's frame
        return read_page_timing(page)
    finally:
        browser.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_500_000, help="points in the cloud")
    args = parser.parse_args()
    machine = machine_line()
    print(machine)

    from playwright.sync_api import sync_playwright

    from aarmvs.view.options import ViewOptions
    from aarmvs.view.server import LoadedCloud, open_viewer

    defaults = ViewOptions()
    with tempfile.TemporaryDirectory() as folder:
        scene = make_scene(Path(folder), args.points)
        with Stopwatch() as read:
            cloud = LoadedCloud.read(scene / "gt" / "points.ply")
        print(f"server: read and shuffle {len(cloud):,} points: {read} [{machine}; {load()}]")
        with Stopwatch() as build:
            viewer = open_viewer(scene, ViewOptions(port=free_port()))
        print(f"server: the whole viewer before it listens (the read included): {build} [{machine}]")
        viewer.stop()
        point_bytes = 3 * 4 + 3  # float32 positions, 8-bit colours
        print(f"messages: the shared subset {defaults.first_points * point_bytes / 1e6:.1f} MB, each chunk "
              f"{defaults.refine_points * point_bytes / 1e6:.1f} MB, the whole cloud {len(cloud) * point_bytes / 1e6:.1f} MB")

        settings = {"tiny cloud (2,000 points)": ViewOptions(max_points=2000),
                    f"subset first ({defaults.first_points:,})": defaults,
                    "whole cloud at once": ViewOptions(first_points=len(cloud))}
        with sync_playwright() as driver:
            for label, options in settings.items():
                options.port = free_port()
                viewer = open_viewer(scene, options)
                try:
                    start = time.perf_counter()
                    timing = time_page(driver, viewer)
                finally:
                    viewer.stop()
                first = timing.first_points
                print(f"page, {label}: first frame {timing.first_draw:.2f} s, first frame with points {first.done:.2f} s "
                      f"({first.count:,} points, that draw {first.done - first.issued:.2f} s; "
                      f"{time.perf_counter() - start:.1f} s in all) [{machine}; {load()}]")
            viewer = open_viewer(scene, ViewOptions(port=free_port()))
            try:
                timing = time_page(driver, viewer, every_draw=True, until_complete=True)
            finally:
                viewer.stop()
        frames = frame_costs(timing.points)
        print(f"page, subset first then chunks: {len(frames)} frames until all {len(cloud):,} points were shown "
              f"[{machine}; {load()}]")
        for issued, count, cost in frames[:30]:
            print(f"  frame at {issued:6.2f} s: {count:>9,} points drawn in {cost:5.2f} s")


def frame_costs(draws) -> list[tuple[float, int, float]]:
    """Points draws grouped into frames (a draw issued within 20 ms of the last one's end is the same frame):
    (when the frame's first draw was issued, its points, the seconds its points draws took)."""
    frames: list[list] = []
    for draw in draws:
        if frames and draw.issued - frames[-1][3] < 0.02:
            frames[-1][1] += draw.count
            frames[-1][2] += draw.done - draw.issued
            frames[-1][3] = draw.done
        else:
            frames.append([draw.issued, draw.count, draw.done - draw.issued, draw.done])
    return [(issued, count, cost) for issued, count, cost, _ in frames]

if __name__ == "__main__":
    main()
