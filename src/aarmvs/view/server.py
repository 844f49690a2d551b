"""``aarmvs view``: a local web viewer of a reconstruction (or a scene), built on viser.

viser (the viewer of nerfstudio) serves a three.js page from Python over a websocket: point clouds,
camera frustums with textures and GUI controls need no JavaScript of our own, and the page works in
any browser, also over SSH port forwarding. The page shows the fused cloud (``fused.ply``, else a
scene's ``gt/points.ply``) with point-size and shown-points controls, every camera as a frustum
textured with its image, the depth and confidence maps of the selected camera (pick it in the list
or click its frustum), and the evaluation's error-coloured clouds when present. A line at the top
of the panel states how many cameras and points are loaded.

For contrast, the background is the grey (dark, middle or light) farthest from most of the points'
brightness; frustums are sized from the scene and the cameras' spacing; the depth maps use the
report's colour range (the sweep's, from the view's cam file). Each page gets its own copy of the
cloud, a uniform subset at once and the rest in chunks (:mod:`aarmvs.view.refine`), so that a
software-rendered browser draws a first frame within seconds.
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
from aarmvs.view.refine import FIRST_CHUNK_DELAY, FIRST_NODE, PageCloud, Refiner, add_cloud_node, subset_point_size
from aarmvs.io.ply import check_usable_cloud, read_ply
from aarmvs.io.previews import confidence_preview, depth_preview, value_range

IMAGE_COLOURS = "image colours"
#: Background candidates (RGB): dark, middle and light grey.
BACKGROUNDS = ((24, 26, 30), (112, 116, 122), (236, 237, 240))
#: Frustum lines that stand apart from each background (the selected one is orange).
FRUSTUM_COLOURS = {BACKGROUNDS[0]: (200, 200, 205), BACKGROUNDS[1]: (20, 20, 20), BACKGROUNDS[2]: (20, 20, 20)}
#: Brightness (0-255) two colours must differ by to stand apart.
CONTRAST = 48.0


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


def brightness(colors: np.ndarray) -> np.ndarray:
    """Rec. 601 luma of ``(N, 3)`` uint8 colours."""
    return np.asarray(colors, np.float64) @ np.array([0.299, 0.587, 0.114])


def contrasting_background(colors: np.ndarray, sample: int = 100_000) -> tuple[int, int, int]:
    """The candidate background that the largest share of ``colors`` differs from by :data:`CONTRAST`
    (of equal shares, the one farther from them on average)."""
    if len(colors) == 0:
        return BACKGROUNDS[0]
    luma = brightness(np.asarray(colors)[:sample])
    scores = []
    for grey in BACKGROUNDS:
        difference = np.abs(luma - brightness(np.array([grey]))[0])
        scores.append(np.mean(difference >= CONTRAST) + 1e-3 * np.mean(difference) / 255.0)  # ties: the farther
    return BACKGROUNDS[int(np.argmax(scores))]


def frustum_scale(size: float, centres: np.ndarray, share: float) -> float:
    """``share`` x the scene's size, at most half the median distance between neighbouring cameras."""
    scale = share * size
    if len(centres) > 1:
        from scipy.spatial import cKDTree

        spacing = float(np.median(cKDTree(centres).query(centres, k=2)[0][:, 1]))
        if spacing > 0:
            scale = min(scale, 0.5 * spacing)
    return scale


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
        low_high = view.depth_range or value_range(depth)  # the report's range where the view has a sweep
        previews["depth"] = depth_preview(downsized_map(depth, longest), *low_high, "viridis")
    if confidence is not None:
        previews["confidence"] = confidence_preview(downsized_map(confidence, longest))
    return previews


def downsized_map(values: np.ndarray, longest: int) -> np.ndarray:
    """A float map subsampled (nearest) so that its longest side is at most ``longest``."""
    step = max(1, math.ceil(max(values.shape) / longest))
    return values[::step, ::step]


def summary_line(cameras: int, points: int, absent: int = 0) -> str:
    """The panel's first line (the browser test reads it); ``absent`` views of pair.txt have no image."""
    line = f"cameras: {cameras} · points: {points:,}"
    return line + (f" · {absent} views of pair.txt skipped (no image)" if absent else "")


def shown_line(on_page: int, target: int) -> str:
    """A page's second line: how many points it shows, and whether more are on their way."""
    if on_page < target:
        return f"shown: {on_page:,} of {target:,}, adding the rest"
    return f"shown: {on_page:,}"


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
        self.frustum_size = frustum_scale(self.size, centres, options.frustum_share)
        self.background = contrasting_background(main.colors if main is not None else np.zeros((0, 3)))
        self.server = viser.ViserServer(host=options.host, port=options.port, label="aarmvs", verbose=False)
        self._lock = threading.Lock()
        self.pages: dict[int, PageCloud] = {}  # the cloud on each open page, by client id
        self._build()
        self.refiner = Refiner(self.pages, self._lock)
        self.server.on_client_connect(self._open_page)
        self.server.on_client_disconnect(self._close_page)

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
        gui.configure_theme(dark_mode=self.background == BACKGROUNDS[0], control_width="large")
        self.server.scene.set_background_image(np.full((4, 4, 3), self.background, np.uint8), format="png")
        shown = min(self.total_points, self.options.max_points)
        self.summary = gui.add_markdown(summary_line(len(self.views), self.total_points, len(self.reconstruction.absent)),
                                       order=0.0)
        self._set_up_and_camera()
        with gui.add_folder("points"):
            self.colouring = gui.add_dropdown("colours", tuple(self.clouds) or (IMAGE_COLOURS,),
                                              initial_value=next(iter(self.clouds), IMAGE_COLOURS))
            self.point_size = gui.add_slider("point size", min=0.0002, max=0.02, step=0.0002,
                                             initial_value=self.options.point_size)
            self.shown = gui.add_number("shown points", initial_value=max(shown, 1), min=1,
                                        max=max(self.total_points, 1), step=1)
        for handle in (self.colouring, self.shown):
            handle.on_update(lambda _: self._show_cloud())
        self.point_size.on_update(lambda _: self._resize_points())
        with gui.add_folder("cameras"):
            self.show_frustums = gui.add_checkbox("show cameras", initial_value=True)
            self.selected = gui.add_dropdown("selected", tuple(view.label for view in self.views),
                                             initial_value=self.views[0].label)
            self.images = {kind: gui.add_image(np.zeros((8, 8, 3), np.uint8), label=kind)
                           for kind in ("image", "depth", "confidence")}
        self.selected.on_update(lambda _: self._show_view(self.selected.value))
        self.show_frustums.on_update(lambda _: self._toggle_frustums())
        self.frustums = [self._add_frustum(view) for view in self.views]
        self.first_node = None
        self._show_cloud()
        self._show_view(self.views[0].label)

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
            f"/cameras/{view.id:08d}", fov=fov, aspect=camera.width / camera.height,
            scale=self.frustum_size, thickness=0.06 * self.frustum_size,
            image=downsized(view.image(), self.options.texture_size), format="jpeg", wxyz=wxyz, position=position,
        )  # fmt: skip
        frustum.on_click(lambda _: self._select(view.label))
        return frustum

    # Updating -----------------------------------------------------------------------------------
    def _select(self, name: str) -> None:
        self.selected.value = name  # fires the dropdown's update, which shows the maps

    def _shown_cloud(self) -> tuple[LoadedCloud | None, int]:
        """The chosen colouring's cloud and how many of its points are shown."""
        cloud = self.clouds.get(self.colouring.value)
        return cloud, 0 if cloud is None else min(max(int(self.shown.value), 1), len(cloud))

    def _open_page(self, client) -> None:
        """A new page (it has the shared subset): its line, and the rest of the cloud in chunks."""
        line = client.gui.add_markdown("", order=0.5)  # below the summary, above the folders
        page = PageCloud(client.scene, lambda on_page, target: setattr(line, "content", shown_line(on_page, target)))
        with self._lock:
            self.pages[client.client_id] = page
            self._start(page, FIRST_CHUNK_DELAY)

    def _close_page(self, client) -> None:
        with self._lock:
            self.pages.pop(client.client_id, None)

    def _start(self, page: PageCloud, delay: float) -> None:
        cloud, count = self._shown_cloud()
        if cloud is not None:
            page.show(cloud.points[:count], cloud.colors[:count], self._point_size(), self.options.first_points,
                      self.options.refine_points, delay)

    def _point_size(self) -> float:
        """The point size for all the shown points (the slider's share of the scene's extent)."""
        return float(self.point_size.value) * self.size

    def _first_size(self) -> float:
        """The shared subset's point size (larger than :meth:`_point_size` when it is a subset)."""
        count = self._shown_cloud()[1]
        return subset_point_size(self._point_size(), min(count, self.options.first_points), count)

    def _show_cloud(self) -> None:
        """The shared subset of the chosen colouring and count; every open page starts again from it."""
        with self._lock:
            cloud, count = self._shown_cloud()
            if self.first_node is not None:
                self.first_node.remove()
                self.first_node = None
            if cloud is None:
                return
            first = min(count, self.options.first_points)
            self.first_node = add_cloud_node(self.server.scene, FIRST_NODE, cloud.points[:first],
                                             cloud.colors[:first], self._first_size())
            for page in self.pages.values():
                self._start(page, 0.0)

    def _resize_points(self) -> None:
        with self._lock:
            if self.first_node is not None:
                self.first_node.point_size = self._first_size()
            for page in self.pages.values():
                page.resize(self._point_size())

    def _show_view(self, name: str) -> None:
        view = next(v for v in self.views if v.label == name)
        previews = map_previews(view, self.options.texture_size)
        for kind, handle in self.images.items():
            handle.visible = kind in previews
            if kind in previews:
                handle.image = previews[kind]
        for frustum, other in zip(self.frustums, self.views):
            frustum.color = (230, 80, 30) if other.label == name else FRUSTUM_COLOURS[self.background]

    def _toggle_frustums(self) -> None:
        for frustum in self.frustums:
            frustum.visible = bool(self.show_frustums.value)

    def stop(self) -> None:
        self.refiner.stop()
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
