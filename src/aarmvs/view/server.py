"""``aarmvs view``: a local web viewer of a reconstruction (or a scene), built on viser.

viser (the viewer of nerfstudio) serves a three.js page from Python over a websocket: point clouds,
camera frustums with textures and GUI controls need no JavaScript of our own, and the page works in
any browser, also over SSH port forwarding. The page shows the fused cloud (``fused.ply``, else a
scene's ``gt/points.ply``) with point-size and shown-points controls, every camera as a frustum
textured with its image, the depth and confidence maps of the selected camera (pick it in the list
or click its frustum), and the evaluation's error-coloured clouds when present. A line at the top
of the panel states how many cameras and points are loaded.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError
from aarmvs.io.reconstruction import Reconstruction, ReconstructionView, read_reconstruction
from aarmvs.view.address import Binding, check_host
from aarmvs.view.options import ViewOptions
from aarmvs.io.ply import check_usable_cloud, read_ply
from aarmvs.io.previews import confidence_preview, depth_preview, value_range

IMAGE_COLOURS = "image colours"


@dataclass(frozen=True)
class LoadedCloud:
    """A cloud shuffled once, so that its first ``k`` points are a uniform subset."""

    points: np.ndarray  # (N, 3) float32
    colors: np.ndarray  # (N, 3) uint8

    @classmethod
    def read(cls, path: Path, seed: int = 0) -> "LoadedCloud":
        cloud = check_usable_cloud(read_ply(path), path)
        order = np.random.default_rng(seed).permutation(len(cloud))
        colors = cloud.colors if cloud.colors is not None else np.full((len(cloud), 3), 200, np.uint8)
        return cls(np.asarray(cloud.points, np.float32)[order], np.asarray(colors, np.uint8)[order])

    def __len__(self) -> int:
        return len(self.points)


def scene_extent(points: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, float]:
    """A robust centre and size of what is shown: the 2-98% box of the points, else of the cameras."""
    basis = points if len(points) else centres
    low, high = np.percentile(basis, [2.0, 98.0], axis=0)
    size = float(np.linalg.norm(high - low))
    if not size > 0:
        size = float(np.linalg.norm(np.ptp(centres, axis=0))) or 1.0
    return (low + high) / 2.0, size


def downsized(image: np.ndarray, longest: int) -> np.ndarray:
    """``image`` with its longest side at most ``longest`` pixels (8-bit)."""
    from PIL import Image

    array = image if image.dtype == np.uint8 else (image // 257).astype(np.uint8)
    height, width = array.shape[:2]
    scale = longest / max(height, width)
    if scale >= 1.0:
        return array
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    return np.asarray(Image.fromarray(array).resize(size, Image.Resampling.BILINEAR))


def camera_pose(view: ReconstructionView) -> tuple[np.ndarray, np.ndarray]:
    """The camera-to-world rotation as a ``wxyz`` quaternion and the camera centre (OpenCV axes, as viser)."""
    import viser.transforms as transforms

    rotation = view.camera.R.T
    return transforms.SO3.from_matrix(rotation).wxyz, view.camera.center


def map_previews(view: ReconstructionView, longest: int) -> dict[str, np.ndarray]:
    """The view's image, depth and confidence previews with colour bars (the maps it has)."""
    previews = {"image": downsized(view.image(), longest)}
    depth, confidence = view.depth(), view.confidence()
    if depth is not None:
        previews["depth"] = depth_preview(downsized_map(depth, longest), *value_range(depth), "viridis")
    if confidence is not None:
        previews["confidence"] = confidence_preview(downsized_map(confidence, longest))
    return previews


def downsized_map(values: np.ndarray, longest: int) -> np.ndarray:
    """A float map subsampled (nearest) so that its longest side is at most ``longest``."""
    step = max(1, math.ceil(max(values.shape) / longest))
    return values[::step, ::step]


def summary_line(cameras: int, points: int, shown: int) -> str:
    """The panel's first line (the browser test reads it)."""
    return f"cameras: {cameras} · points: {points:,} · shown: {shown:,}"


class ReconstructionViewer:
    """The viser scene and panel of one reconstruction."""

    def __init__(self, reconstruction: Reconstruction, options: ViewOptions, binding: Binding | None = None) -> None:
        import viser

        self.reconstruction, self.options = reconstruction, options
        self.binding = binding or check_host(options.host)
        path = reconstruction.cloud_path
        self.clouds: dict[str, LoadedCloud] = {}
        if path is not None:
            self.clouds[IMAGE_COLOURS] = LoadedCloud.read(path)
        for label, error_path in reconstruction.error_cloud_paths().items():
            self.clouds[label] = LoadedCloud.read(error_path)
        self.views = [reconstruction.views[v] for v in sorted(reconstruction.views)]
        centres = np.stack([view.camera.center for view in self.views])
        main = self.clouds.get(IMAGE_COLOURS)
        self.centre, self.size = scene_extent(main.points if main is not None else np.zeros((0, 3)), centres)
        self.server = viser.ViserServer(host=options.host, port=options.port, label="aarmvs", verbose=False)
        self._lock = threading.Lock()
        self._build()

    @property
    def url(self) -> str:
        """A URL that opens the viewer on this machine."""
        return self.binding.url(self.server.get_port())

    @property
    def warning(self) -> str | None:
        """Said when other machines can reach the viewer (:meth:`Binding.warning`)."""
        return self.binding.warning(self.server.get_port())

    @property
    def total_points(self) -> int:
        cloud = self.clouds.get(IMAGE_COLOURS)
        return len(cloud) if cloud is not None else 0

    # Building -----------------------------------------------------------------------------------
    def _build(self) -> None:
        gui = self.server.gui
        shown = min(self.total_points, self.options.max_points)
        self.summary = gui.add_markdown(summary_line(len(self.views), self.total_points, shown))
        self._set_up_and_camera()
        with gui.add_folder("points"):
            self.colouring = gui.add_dropdown("colours", tuple(self.clouds) or (IMAGE_COLOURS,),
                                              initial_value=next(iter(self.clouds), IMAGE_COLOURS))
            self.point_size = gui.add_slider("point size", min=0.0002, max=0.02, step=0.0002,
                                             initial_value=self.options.point_size)
            self.shown = gui.add_slider("shown points", min=min(1000, max(shown, 1)), max=max(self.total_points, 1),
                                        step=1000 if self.total_points > 10_000 else 1, initial_value=max(shown, 1))
        for handle in (self.colouring, self.point_size, self.shown):
            handle.on_update(lambda _: self._show_cloud())
        with gui.add_folder("cameras"):
            self.show_frustums = gui.add_checkbox("show cameras", initial_value=True)
            self.selected = gui.add_dropdown("selected", tuple(view.name for view in self.views),
                                             initial_value=self.views[0].name)
            self.images = {kind: gui.add_image(np.zeros((8, 8, 3), np.uint8), label=kind)
                           for kind in ("image", "depth", "confidence")}
        self.selected.on_update(lambda _: self._show_view(self.selected.value))
        self.show_frustums.on_update(lambda _: self._toggle_frustums())
        self.frustums = [self._add_frustum(view) for view in self.views]
        self._show_cloud()
        self._show_view(self.views[0].name)

    def _set_up_and_camera(self) -> None:
        """Up is the cameras' mean up (-y in OpenCV axes); the first look is from the mean camera centre."""
        ups = np.stack([-view.camera.R[1] for view in self.views])
        up = ups.mean(axis=0)
        self.server.scene.set_up_direction(up / (np.linalg.norm(up) or 1.0))
        centres = np.stack([view.camera.center for view in self.views])
        start = self.centre + 1.25 * (centres.mean(axis=0) - self.centre)
        self.server.initial_camera.position = tuple(float(v) for v in start)
        self.server.initial_camera.look_at = tuple(float(v) for v in self.centre)
        self.server.initial_camera.up = tuple(float(v) for v in up / (np.linalg.norm(up) or 1.0))

    def _add_frustum(self, view: ReconstructionView):
        wxyz, position = camera_pose(view)
        camera = view.camera
        fov = 2.0 * math.atan2(camera.height / 2.0, camera.K[1, 1])
        frustum = self.server.scene.add_camera_frustum(
            f"/cameras/{view.name}", fov=fov, aspect=camera.width / camera.height,
            scale=self.options.frustum_share * self.size, thickness=0.002 * self.size,
            image=downsized(view.image(), self.options.texture_size), format="jpeg", wxyz=wxyz, position=position,
        )  # fmt: skip
        frustum.on_click(lambda _: self._select(view.name))
        return frustum

    # Updating -----------------------------------------------------------------------------------
    def _select(self, name: str) -> None:
        self.selected.value = name  # fires the dropdown's update, which shows the maps

    def _show_cloud(self) -> None:
        with self._lock:
            cloud = self.clouds.get(self.colouring.value)
            if cloud is None:
                return
            count = min(int(self.shown.value), len(cloud))
            self.server.scene.add_point_cloud(
                "/cloud", cloud.points[:count], cloud.colors[:count],
                point_size=float(self.point_size.value) * self.size, point_shape="rounded", precision="float32",
            )  # fmt: skip
            self.summary.content = summary_line(len(self.views), self.total_points, count)

    def _show_view(self, name: str) -> None:
        view = next(v for v in self.views if v.name == name)
        previews = map_previews(view, self.options.texture_size)
        for kind, handle in self.images.items():
            handle.visible = kind in previews
            if kind in previews:
                handle.image = previews[kind]
        for frustum, other in zip(self.frustums, self.views):
            frustum.color = (230, 80, 30) if other.name == name else (20, 20, 20)

    def _toggle_frustums(self) -> None:
        for frustum in self.frustums:
            frustum.visible = bool(self.show_frustums.value)

    def stop(self) -> None:
        self.server.stop()


def open_viewer(root: str | Path, options: ViewOptions) -> ReconstructionViewer:
    """Reads ``root`` and starts serving its viewer (returns at once; the server runs in threads)."""
    options.validate()
    binding = check_host(options.host)  # before any reading: a bad host fails at once
    reconstruction = read_reconstruction(root)
    if not reconstruction.views:
        raise AarmvsError(f"{root}: no views to show")
    return ReconstructionViewer(reconstruction, options, binding)


def serve_until_interrupted(viewer: ReconstructionViewer) -> None:
    """Blocks until Ctrl-C (or SIGTERM), then stops the server."""
    signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started with SIGINT ignored
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
