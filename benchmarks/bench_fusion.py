"""Times filtering + fusion of a DTU-sized scene: 49 views at 800x600, depth maps read from disk.

The scene is analytic (a sphere resting on a tilted plane, seen by 49 cameras on two arcs like the
DTU rig), so every depth map is exact and nearly every pixel survives: the worst case for fusion.
Depth and confidence maps are written as PFM files first; the timed part reads them back, filters
against 10 sources per view and fuses (points, colours, normals), as the pipeline does.

    python benchmarks/bench_fusion.py [--views 49] [--size 800x600] [--device cpu|cuda] [--threads N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from aarmvs.geometry.camera import Camera
from common import machine_line, parse_size
from aarmvs.io.pfm import read_pfm, write_pfm
from aarmvs.pipeline.fusion.fuse import FusionOptions, fuse_scene

SPHERE_CENTRE = np.array([0.0, 0.0, 0.0])
SPHERE_RADIUS = 120.0
PLANE_NORMAL = np.array([0.1, -0.15, -1.0]) / np.linalg.norm([0.1, -0.15, -1.0])
PLANE_OFFSET = PLANE_NORMAL @ np.array([0.0, 0.0, SPHERE_RADIUS])  # the sphere touches the plane


def look_at(centre: np.ndarray, target: np.ndarray, width: int, height: int) -> Camera:
    """A camera at ``centre`` facing ``target`` (image y towards world +y), DTU-like focal length."""
    forward = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross([0.0, 1.0, 0.0], forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    focal = 1.8 * width
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(K, rotation, -rotation @ centre, width, height)


def rig(views: int, width: int, height: int) -> list[Camera]:
    """Cameras on two arcs 600 units from the sphere, like the DTU rig's rows."""
    rows = 2
    per_row = [views // rows + (1 if r < views % rows else 0) for r in range(rows)]
    cameras = []
    for row, count in enumerate(per_row):
        elevation = 0.25 + 0.3 * row
        for azimuth in np.linspace(-0.8, 0.8, count):
            direction = np.array([np.sin(azimuth), -np.sin(elevation), -np.cos(azimuth)])
            cameras.append(look_at(600.0 * direction / np.linalg.norm(direction), SPHERE_CENTRE, width, height))
    return cameras


def analytic_depth(camera: Camera) -> np.ndarray:
    """Exact depth of the sphere-on-plane scene (ray casting; the nearer surface wins)."""
    grid = camera.pixel_grid()
    rays = np.concatenate([grid, np.ones_like(grid[..., :1])], -1) @ np.linalg.inv(camera.K).T @ camera.R
    with np.errstate(divide="ignore", invalid="ignore"):
        plane = (PLANE_OFFSET - PLANE_NORMAL @ camera.center) / (rays @ PLANE_NORMAL)
        offset = camera.center - SPHERE_CENTRE
        a, b = (rays * rays).sum(-1), 2 * (rays @ offset)
        disc = b * b - 4 * a * (offset @ offset - SPHERE_RADIUS**2)
        sphere = (-b - np.sqrt(disc)) / (2 * a)
    plane = np.where(plane > 0, plane, np.inf)
    sphere = np.where((disc >= 0) & (sphere > 0), sphere, np.inf)
    depth = np.minimum(plane, sphere)
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def nearest_pairs(cameras: list[Camera], count: int = 10) -> dict[int, list[int]]:
    """Each view's sources: the ``count`` cameras with the closest centres."""
    centres = np.stack([c.center for c in cameras])
    distances = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    return {i: [int(j) for j in np.argsort(distances[i])[1 : count + 1]] for i in range(len(cameras))}


def write_scene(folder: Path, cameras: list[Camera]) -> None:
    """Depth and confidence PFMs of every view."""
    for view, camera in enumerate(cameras):
        write_pfm(folder / f"{view:08d}_depth.pfm", analytic_depth(camera))
        write_pfm(folder / f"{view:08d}_confidence.pfm", np.full((camera.height, camera.width), 0.9, np.float32))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--views", type=int, default=49, help="number of views")
    parser.add_argument("--size", type=parse_size, default="800x600", help="depth-map size WxH")
    parser.add_argument("--device", default="cpu", help="torch device")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    width, height = args.size
    print(machine_line(torch.get_num_threads()))
    cameras = rig(args.views, width, height)
    pairs = nearest_pairs(cameras)
    images = {v: np.full((height, width, 3), 128, np.uint8) for v in range(args.views)}

    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        write_scene(folder, cameras)
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        start, start_cpu = time.perf_counter(), time.process_time()
        depths = {v: torch.from_numpy(read_pfm(folder / f"{v:08d}_depth.pfm")).to(args.device) for v in pairs}
        confidences = {
            v: torch.from_numpy(read_pfm(folder / f"{v:08d}_confidence.pfm")).to(args.device) for v in pairs
        }
        loaded = time.perf_counter()
        result = fuse_scene(depths, confidences, dict(enumerate(cameras)), images, pairs, FusionOptions(),
                            progress=False)
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        done, done_cpu = time.perf_counter(), time.process_time()

    kept = sum(s.final for s in result.stats.values()) / sum(s.pixels for s in result.stats.values())
    print(f"device {args.device}, torch threads {torch.get_num_threads()}, {args.views} views at {width}x{height}")
    print(f"read depth + confidence maps: {loaded - start:.2f} s")
    print(f"filter + fuse: {done - loaded:.2f} s ({(done - loaded) / args.views:.3f} s per view)")
    print(f"total: {done - start:.2f} s ({(done - start) / args.views:.3f} s per view)")
    print(f"process CPU time (all threads): {done_cpu - start_cpu:.2f} s (wall time above includes waiting "
          "for a shared CPU)")
    print(f"points: {len(result.points)} ({100 * kept:.1f}% of pixels kept)")


if __name__ == "__main__":
    main()
