"""Scenes: the real DTU scene, write/read round trips, BlendedMVS layout, validation messages."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.io.cams import read_cam, write_cam
from aarmvs.io.images import write_image
from aarmvs.io.pairs import write_pairs
from aarmvs.io.scene import Scene, View, read_scene, write_scene
from tests.support import SHARED

DTU_MVSNET = SHARED / "data" / "dtu_scan24_mvsnet"


def _camera(k: int, width=40, height=30) -> Camera:
    angle = 0.1 * k
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    K = np.array([[50.0, 0, 19.5], [0, 50.0, 14.5], [0, 0, 1]])
    return Camera(K, R, np.array([0.1 * k, 0.0, 2.0]), width, height)


def _small_scene(root: Path, count=4) -> tuple[Scene, dict[int, np.ndarray]]:
    rng = np.random.default_rng(3)
    views = {k: View(k, root / f"src{k}.png", _camera(k), 1.0 + k, 0.01, 128 if k % 2 else None,
                     (2.27 + k) if k % 2 else None) for k in range(count)}  # fmt: skip
    pairs = {k: [((k + d) % count, 10.0 - d) for d in range(1, count)] for k in range(count)}
    images = {k: rng.integers(0, 256, size=(30, 40, 3), dtype=np.uint8) for k in range(count)}
    return Scene(root, views, pairs), images


@pytest.fixture
def written(tmp_path):
    scene, images = _small_scene(tmp_path / "unused")
    write_scene(tmp_path / "scene", scene, images)
    return tmp_path / "scene", scene, images


def test_write_then_read_round_trip(written):
    root, scene, images = written
    back = read_scene(root)
    assert back.view_ids == scene.view_ids and back.pairs == scene.pairs
    for k in scene.view_ids:
        a, b = scene.views[k], back.views[k]
        assert np.array_equal(a.camera.K, b.camera.K) and np.array_equal(a.camera.extrinsic, b.camera.extrinsic)
        assert b.camera.size == (40, 30) and b.image_path == root / "images" / f"{k:08d}.png"
        assert (a.depth_min, a.depth_interval, a.num_depth, a.depth_max) == (
            b.depth_min, b.depth_interval, b.num_depth, b.depth_max)  # fmt: skip
        assert np.array_equal(back.load_image(k), images[k])


def test_write_scene_copies_image_files(written, tmp_path):
    root, _, _ = written
    scene = read_scene(root)
    copy = write_scene(tmp_path / "copy", scene)
    again = read_scene(copy)
    assert (copy / "images" / "00000002.png").read_bytes() == (root / "images" / "00000002.png").read_bytes()
    assert again.pairs == scene.pairs
    write_scene(copy, again)  # onto itself: nothing changes
    assert read_scene(copy).pairs == scene.pairs


def test_write_scene_refuses_folder_with_other_views(written, tmp_path):
    root, scene, images = written
    smaller, small_images = _small_scene(tmp_path / "unused", count=2)
    with pytest.raises(AarmvsError, match="00000003.png, which is not a view of this scene"):
        write_scene(root, smaller, small_images)


def test_sources(written):
    scene = read_scene(written[0])
    assert scene.sources(0, 2) == [1, 2]
    assert scene.sources(0, 10) == [1, 2, 3]
    empty = Scene(scene.root, scene.views, {0: []})
    with pytest.raises(AarmvsError, match="view 0 has no source views"):
        empty.sources(0, 3)
    with pytest.raises(AarmvsError, match="view 1 has no source views"):
        empty.sources(1, 3)
    with pytest.raises(AarmvsError, match="no view 9"):
        scene.sources(9, 3)


def test_real_dtu_scene():
    if not DTU_MVSNET.exists():
        pytest.skip("shared DTU scan24 MVSNet data not available")
    scene = read_scene(DTU_MVSNET)
    assert scene.view_ids == list(range(49))
    view = scene.views[0]
    assert view.camera.size == (1600, 1200) and view.image_path.name == "00000000.jpg"
    assert view.camera.K[0, 0] == pytest.approx(2892.3305) and view.camera.t[0] == pytest.approx(-191.01961)
    assert (view.depth_min, view.depth_interval, view.num_depth) == (425.0, 2.5, None)
    assert scene.sources(0, 3) == [10, 1, 9] and len(scene.pairs) == 49
    assert scene.load_image(0).shape == (1200, 1600, 3)


def test_blendedmvs_layout(tmp_path):
    root = tmp_path / "bmvs"
    for k in range(2):
        write_image(root / "blended_images" / f"{k:08d}.jpg", np.full((30, 40, 3), 100, np.uint8))
        write_image(root / "blended_images" / f"{k:08d}_masked.jpg", np.zeros((30, 40, 3), np.uint8))
        camera = _camera(k)
        write_cam(root / "cams" / f"{k:08d}_cam.txt", camera.extrinsic, camera.K, 1.0, 0.01, 128, 2.27)
    write_pairs(root / "cams" / "pair.txt", {0: [(1, 5.0)], 1: [(0, 5.0)]})
    scene = read_scene(root)
    assert scene.view_ids == [0, 1] and scene.sources(1, 5) == [0]
    assert scene.views[1].image_path.name == "00000001.jpg" and scene.views[1].depth_max == 2.27


def _break(root: Path, how: str) -> str:
    """Breaks a written scene in one way; returns the expected message part."""
    if how == "no_cam":
        (root / "cams" / "00000002_cam.txt").unlink()
        return "view 2 has an image (images/00000002.png) but no cams/00000002_cam.txt"
    if how == "no_image":
        (root / "images" / "00000003.png").unlink()
        return "view 3 has a cam file (00000003_cam.txt) but no image in images/"
    if how == "pair_names_missing_view":
        (root / "pair.txt").write_text("5\n0\n1 1 1\n1\n1 0 1\n2\n1 0 1\n3\n1 0 1\n52\n1 0 1\n")
        return "pair.txt: line 10 names view 52, which has no image in images/"
    if how == "pair_names_missing_source":
        (root / "pair.txt").write_text("1\n0\n2 1 1 52 1\n")
        return "pair.txt: line 3 names view 52, which has no image in images/"
    if how == "unreadable_image":
        (root / "images" / "00000001.png").write_bytes(b"junk")
        return "00000001.png: cannot read image"
    if how == "bad_depth":
        path = root / "cams" / "00000001_cam.txt"
        path.write_text(path.read_text().replace("2.0 0.01 128", "-2.0 0.01 128"))
        return "00000001_cam.txt: depth range must be finite and positive"
    if how == "no_pairs":
        (root / "pair.txt").unlink()
        return "pair.txt: missing pair file"
    if how == "no_cams":
        shutil.rmtree(root / "cams")
        return "missing cams/ folder"
    if how == "no_images":
        shutil.rmtree(root / "images")
        return "not a scene folder: no images/ (MVSNet) or blended_images/ (BlendedMVS) folder"
    if how == "two_images_one_view":
        shutil.copy(root / "images" / "00000000.png", root / "images" / "00000000.jpg")
        return "view 0 has two files: 00000000.jpg and 00000000.png"
    raise AssertionError(how)


@pytest.mark.parametrize(
    "how",
    ["no_cam", "no_image", "pair_names_missing_view", "pair_names_missing_source", "unreadable_image",
     "bad_depth", "no_pairs", "no_cams", "no_images", "two_images_one_view"],
)  # fmt: skip
def test_validation_messages(written, how):
    root = written[0]
    expected = _break(root, how)
    with pytest.raises(AarmvsError) as caught:
        read_scene(root)
    assert expected in str(caught.value) and str(root) in str(caught.value)


def test_missing_scene_folder(tmp_path):
    with pytest.raises(AarmvsError, match="scene folder does not exist"):
        read_scene(tmp_path / "nowhere")


def test_load_image_checks_size(written):
    root = written[0]
    write_image(root / "images" / "00000001.png", np.zeros((20, 40, 3), np.uint8))
    scene = read_scene(root)  # the camera takes the file's size
    assert scene.views[1].camera.size == (40, 20)
    view = scene.views[1]
    scene.views[1] = View(1, view.image_path, _camera(1), view.depth_min, view.depth_interval)
    with pytest.raises(AarmvsError, match="image is 40x20, camera expects 40x30"):
        scene.load_image(1)


def test_view_rejects_bad_depth_range(tmp_path):
    with pytest.raises(AarmvsError, match="view 4: depth range must be finite and positive"):
        View(4, tmp_path / "a.png", _camera(0), 0.0, 0.1)


def test_scene_rejects_pairs_naming_unknown_views(tmp_path):
    scene, _ = _small_scene(tmp_path)
    with pytest.raises(AarmvsError, match="the pairs name view 7"):
        Scene(tmp_path, scene.views, {0: [(7, 1.0)]})


def test_written_cam_depth_lines(written):
    root = written[0]
    assert (root / "cams" / "00000000_cam.txt").read_text().splitlines()[-1] == "1.0 0.01"
    assert read_cam(root / "cams" / "00000001_cam.txt").num_depth == 128


def test_partial_read_leaves_out_views_without_images(written):
    """What ``--ref-views 1,3`` leaves in its output: the images and cams of views 1 and 3 beside the whole
    scene's pair file. A plain read refuses the folder; a partial one keeps views 1 and 3 and their pairs
    among themselves, and lists the rest."""
    root, scene, _ = written
    for view_id in (0, 2):
        next((root / "images").glob(f"{view_id:08d}.*")).unlink()
        (root / "cams" / f"{view_id:08d}_cam.txt").unlink()
    with pytest.raises(AarmvsError, match="names view 0, which has no image in images/"):
        read_scene(root)
    partial = read_scene(root, partial=True)
    assert sorted(partial.views) == [1, 3] and partial.absent == (0, 2)
    assert partial.pairs == {ref: [(src, score) for src, score in scene.pairs[ref] if src in (1, 3)] for ref in (1, 3)}
    assert all(partial.pairs.values())
