"""A page's cloud: the shared subset, then chunks of the page's own, with the point size fitted to the density."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from aarmvs.view.refine import FIRST_NODE, MAX_ENLARGEMENT, PageCloud, chunk_stops, subset_point_size


def test_chunks_reach_the_count_and_points_shrink_as_the_density_grows() -> None:
    assert chunk_stops(100, 200, 1000) == [100, 300, 500, 700, 900, 1000]
    assert chunk_stops(100, 200, 60) == [60]
    assert subset_point_size(2.0, 1000, 1000) == 2.0
    assert subset_point_size(2.0, 250, 1000) == pytest.approx(4.0)  # a quarter of the points: twice as far apart
    assert subset_point_size(2.0, 1, 1000) == pytest.approx(2.0 * MAX_ENLARGEMENT)


@pytest.fixture
def scene():
    viser = pytest.importorskip("viser", reason="pip install 'aarmvs[view]'")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    yield server.scene
    server.stop()


def test_a_page_gets_the_subset_then_every_chunk_and_says_so(scene) -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(1000, 3)).astype(np.float32)
    colors = rng.integers(0, 256, (1000, 3), dtype=np.uint8)
    said: list[tuple[int, int]] = []
    page = PageCloud(scene, lambda on_page, target: said.append((on_page, target)), interval=0.0)
    page.show(points, colors, 0.5, first=100, chunk=400, delay=60.0)
    assert said == [(100, 1000)] and not page.handles  # the server's shared subset is all the page has
    assert not page.refine()  # not due yet
    page.due = 0.0
    assert page.refine()
    assert [handle.name for handle in page.handles] == [FIRST_NODE, "/cloud/1"]  # its own copy shadows the subset
    assert [handle.point_size for handle in page.handles] == [subset_point_size(0.5, 500, 1000)] * 2
    while page.refine():
        pass
    assert said == [(100, 1000), (500, 1000), (900, 1000), (1000, 1000)] and page.complete
    assert np.array_equal(np.concatenate([handle.points for handle in page.handles]), points)
    assert np.array_equal(np.concatenate([handle.colors for handle in page.handles]), colors)
    assert {handle.point_size for handle in page.handles} == {0.5}  # all the points: the size for all of them
    page.resize(0.25)
    assert {handle.point_size for handle in page.handles} == {0.25}
    page.show(points[:50], colors[:50], 0.5, first=100, chunk=400)
    assert not page.handles and page.complete and said[-1] == (50, 50)  # a small cloud: the subset is all of it
