"""A large cloud on a page: a subset at once, then the rest in chunks.

A software-rendered browser (SwiftShader: no GPU, or a remote desktop) spends microseconds per point on
every frame, so a page that got 1.5 M points at once shows nothing for tens of seconds. The server's
scene (which every new page receives as it opens) therefore holds only the first ``first`` points (a
uniform subset, the cloud being shuffled); each page then gets ``chunk`` more at a time, as nodes of
its own, until the shown count is reached. Its first chunk brings a copy of the subset, which shadows
the shared one on that page (viser draws a page's own node in place of the server's of the same name),
so that each page's points can shrink as its density grows: while a page holds a subset its points
are drawn larger by the square root of the missing density (at most :data:`MAX_ENLARGEMENT`), so that
the subset covers the surface as the whole cloud will. The page's own line says how many points it shows.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: The largest factor by which a subset's points are drawn larger than the whole cloud's (2 x the side
#: is 4 x the pixels each point costs in a software renderer).
MAX_ENLARGEMENT = 2.0
#: Seconds from a page's connection (its first frame is being drawn) to its first chunk.
FIRST_CHUNK_DELAY = 2.0
#: Seconds between a page's chunks.
REFINE_INTERVAL = 1.0
#: The name of the cloud's first node (the subset), in the server's scene and shadowed by each page's copy.
FIRST_NODE = "/cloud/0"


def add_cloud_node(scene, name: str, points: np.ndarray, colors: np.ndarray, size: float):
    """A viser point-cloud node (rounded points, float32 positions); returns its handle."""
    return scene.add_point_cloud(name, points, colors, point_size=size, point_shape="rounded", precision="float32")


def subset_point_size(size: float, on_page: int, count: int) -> float:
    """The point size for ``on_page`` of ``count`` points, where ``size`` suits all ``count``: larger by the
    square root of the missing density (a surface sampled ``k`` times more sparsely has points ``sqrt(k)``
    times farther apart), at most :data:`MAX_ENLARGEMENT` times."""
    if on_page <= 0 or on_page >= count:
        return size
    return size * min(MAX_ENLARGEMENT, math.sqrt(count / on_page))


def chunk_stops(first: int, chunk: int, count: int) -> list[int]:
    """The points on a page after each step: ``first``, then ``chunk`` more each step, up to ``count``."""
    stops = [min(first, count)]
    while stops[-1] < count:
        stops.append(min(stops[-1] + chunk, count))
    return stops


@dataclass
class PageCloud:
    """The cloud on one page (viser's per-client scene) beyond the shared subset, and what the page is told."""

    scene: object  # viser's client-scoped SceneApi
    say: Callable[[int, int], None]  # say(points on the page, points to show)
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    size: float = 1.0
    stops: list[int] = field(default_factory=list)
    step: int = 0
    due: float = 0.0
    handles: list = field(default_factory=list)
    interval: float = REFINE_INTERVAL
    """Seconds between chunks."""

    @property
    def on_page(self) -> int:
        return self.stops[self.step] if self.stops else 0

    @property
    def complete(self) -> bool:
        return self.step >= len(self.stops) - 1

    def show(self, points: np.ndarray, colors: np.ndarray, size: float, first: int, chunk: int,
             delay: float = FIRST_CHUNK_DELAY) -> None:
        """Starts the page again from the shared subset (the first ``first`` of ``points``, which the server's
        scene holds); the rest come with :meth:`refine`, the first chunk ``delay`` seconds from now. ``size``
        is the point size for all the points."""
        for handle in self.handles:
            handle.remove()  # the server's subset is drawn again
        self.handles, self.points, self.colors, self.size = [], points, colors, size
        self.stops, self.step = chunk_stops(first, chunk, len(points)), 0
        self.due = time.monotonic() + delay
        self.say(self.on_page, len(points))

    def refine(self) -> bool:
        """Adds the next chunk when it is due (the first time with the page's own copy of the subset, which
        shadows the server's); returns whether one was added."""
        if self.complete or time.monotonic() < self.due:
            return False
        self.step += 1
        size = subset_point_size(self.size, self.on_page, len(self.points))
        if not self.handles:
            self.handles.append(add_cloud_node(self.scene, FIRST_NODE, self.points[: self.stops[0]],
                                               self.colors[: self.stops[0]], size))
        start, stop = self.stops[self.step - 1], self.stops[self.step]
        for handle in self.handles:
            handle.point_size = size
        self.handles.append(add_cloud_node(self.scene, f"/cloud/{self.step}", self.points[start:stop],
                                           self.colors[start:stop], size))
        self.due = time.monotonic() + self.interval
        self.say(self.on_page, len(self.points))
        return True

    def resize(self, size: float) -> None:
        """A new point size for all the points (the page keeps what it has)."""
        self.size = size
        for handle in self.handles:
            handle.point_size = subset_point_size(size, self.on_page, len(self.points))


class Refiner:
    """One thread that adds every page's next chunk when it is due (holding ``lock``, which also guards
    the pages' other changes)."""

    def __init__(self, pages: dict[int, PageCloud], lock: threading.Lock, tick: float = 0.1) -> None:
        self.pages, self.lock, self.tick = pages, lock, tick
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="aarmvs-refine", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.tick):
            with self.lock:
                for page in list(self.pages.values()):
                    page.refine()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
