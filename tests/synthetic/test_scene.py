"""Generated synthetic scenes: layout on disk, exact multi-view consistency, determinism, structures."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from aarmvs.cli import main as cli_main
from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.io.cams import read_cam
from aarmvs.io.images import read_image
from aarmvs.io.pairs import read_pairs
from aarmvs.io.pfm import read_pfm
from aarmvs.io.ply import read_ply
from aarmvs.synthetic.layout import build_scene_model, camera_rig
from aarmvs.synthetic.render import render_view
from aarmvs.pipeline.run.demo import SYNTHETIC
from aarmvs.synthetic.scene import SMALL, SynthOptions, generate_scene
from tests.demo_run import GROUP as DEMO_GROUP
from tests.demo_run import demo_run_once, demo_selected

TINY = SynthOptions(views=3, size=(96, 80))


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory) -> Path:
    """The small default (5 views, 320x256), generated once for this module."""
    return generate_scene(tmp_path_factory.mktemp("synth") / "small", options=SMALL)


def _view(root: Path, view_id: int) -> tuple[Camera, np.ndarray]:
    cam = read_cam(root / "cams" / f"{view_id:08d}_cam.txt")
    depth = read_pfm(root / "gt" / "depth" / f"{view_id:08d}.pfm").astype(np.float64)
    return Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, depth.shape[1], depth.shape[0]), depth


def _reprojection_agreement(camera_i, depth_i, camera_j, depth_j) -> tuple[int, float]:
    """Back-projects view i's depth into view j: (co-visible count, fraction within 0.1% depth).

    Co-visible: the point projects inside j, the four pixels around it hit surfaces within 1% of
    each other (no depth edge), and j's depth there (bilinear in inverse depth, exact on planes)
    is within 1% of the point's depth (not occluded in j).
    """
    valid = depth_i > 0
    points = camera_i.unproject(camera_i.pixel_grid()[valid], depth_i[valid])
    uv, z = camera_j.project(points)
    col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (z > 0) & (col >= 0) & (row >= 0) & (col + 1 < camera_j.width) & (row + 1 < camera_j.height)
    col, row, fu, fv, z = col[inside], row[inside], uv[inside, 0] - col[inside], uv[inside, 1] - row[inside], z[inside]
    corners = np.stack([depth_j[row, col], depth_j[row, col + 1], depth_j[row + 1, col], depth_j[row + 1, col + 1]])
    smooth = (corners > 0).all(axis=0) & (corners.max(axis=0) <= 1.01 * corners.min(axis=0))
    inverse = 1.0 / np.where(corners > 0, corners, 1.0)
    top = (1 - fu) * inverse[0] + fu * inverse[1]
    bottom = (1 - fu) * inverse[2] + fu * inverse[3]
    observed = 1.0 / ((1 - fv) * top + fv * bottom)
    relative = np.abs(observed - z) / z
    covisible = smooth & (relative < 0.01)
    return int(covisible.sum()), float((relative[covisible] < 1e-3).mean())


def test_layout_on_disk(small_scene):
    names = sorted(p.name for p in (small_scene / "images").iterdir())
    assert names == [f"{i:08d}.png" for i in range(5)]
    for sub, suffix in (("cams", "_cam.txt"), ("gt/depth", ".pfm"), ("gt/mask", ".png")):
        assert sorted(p.name for p in (small_scene / sub).iterdir()) == [f"{i:08d}{suffix}" for i in range(5)]
    assert read_image(small_scene / "images" / "00000000.png").shape == (256, 320, 3)
    assert not list(small_scene.parent.glob(".small.tmp-*")), "staging folder left behind"
    description = json.loads((small_scene / "gt" / "scene.json").read_text())
    assert description["units"] == "mm" and len(description["objects"]) >= 8


def test_cam_files_read_back_equal_to_the_rig(small_scene):
    cameras = camera_rig(SMALL.views, SMALL.size, SMALL.seed, SMALL.rig)
    for view_id, camera in enumerate(cameras):
        cam = read_cam(small_scene / "cams" / f"{view_id:08d}_cam.txt")
        np.testing.assert_array_equal(cam.extrinsic, camera.extrinsic)
        np.testing.assert_array_equal(cam.intrinsic, camera.K)
        assert cam.intrinsic[0, 0] == pytest.approx(1.4 * 320)
        depth = read_pfm(small_scene / "gt" / "depth" / f"{view_id:08d}.pfm")
        hit = depth[depth > 0]
        # The hypotheses cover every ground-truth depth of the view; 400-1200 mm like DTU.
        assert cam.depth_min <= hit.min() and cam.depth_min + (cam.num_depth - 1) * cam.depth_interval >= hit.max()
        assert 400 <= hit.min() and hit.max() <= 1200


def test_depth_mask_and_cams_agree_across_views(small_scene):
    for i in range(SMALL.views):
        camera_i, depth_i = _view(small_scene, i)
        mask = read_image(small_scene / "gt" / "mask" / f"{i:08d}.png")[..., 0]
        np.testing.assert_array_equal(mask == 255, depth_i > 0)
        for j in (i - 1, i + 1):
            if not 0 <= j < SMALL.views:
                continue
            count, agreement = _reprojection_agreement(camera_i, depth_i, *_view(small_scene, j))
            assert count > 0.5 * depth_i.size, f"views {i}->{j}: only {count} co-visible pixels"
            assert agreement >= 0.99, f"views {i}->{j}: {agreement:.4f} within 0.1%"


def test_the_consistency_check_detects_a_one_pixel_calibration_error(small_scene):
    camera_i, depth_i = _view(small_scene, 1)
    camera_j, depth_j = _view(small_scene, 2)
    K = camera_j.K.copy()
    K[0, 2] += 1.0
    _, agreement = _reprojection_agreement(camera_i, depth_i, Camera(K, camera_j.R, camera_j.t, 320, 256), depth_j)
    assert agreement < 0.99


def test_pairs_rank_neighbouring_views_first(small_scene):
    pairs = read_pairs(small_scene / "pair.txt")
    assert sorted(pairs) == list(range(5))
    for ref, sources in pairs.items():
        scores = [score for _, score in sources]
        assert 1 <= len(sources) <= 10 and scores == sorted(scores, reverse=True)
        assert ref not in [src for src, _ in sources]
        assert sources[0][0] in (ref - 1, ref + 1)


def test_ground_truth_points_lie_on_surfaces_seen_by_two_views(small_scene):
    cloud = read_ply(small_scene / "gt" / "points.ply")
    assert len(cloud) > 100_000 and cloud.colors is not None and cloud.normals is not None
    assert cloud.colors.std(axis=0).min() > 10  # coloured, not constant
    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-5)
    seen_by = np.zeros(len(cloud), dtype=int)
    relatives = []
    for view_id in range(SMALL.views):
        camera, depth = _view(small_scene, view_id)
        uv, z = camera.project(cloud.points.astype(np.float64))
        col, row = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (col >= 0) & (row >= 0) & (col < 320) & (row < 256) & (z > 0)
        relative = np.full(len(cloud), np.inf)
        relative[inside] = np.abs(depth[row[inside], col[inside]] - z[inside]) / z[inside]
        seen_by += relative < 0.01
        relatives.append(relative[relative < 0.01])
    # Every point is on a surface at least two views see, within a fraction of a pixel footprint.
    assert np.all(seen_by >= 2)
    assert np.median(np.concatenate(relatives)) < 1e-3


def test_same_seed_same_bytes_other_seed_other_images(tmp_path):
    first = generate_scene(tmp_path / "a", options=TINY)
    second = generate_scene(tmp_path / "b", options=TINY)
    other = generate_scene(tmp_path / "c", options=SynthOptions(views=3, size=(96, 80), seed=1))
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert len(files) == 3 * 4 + 3 + 1  # per view 4 files, 3 scene files, the manifest
    for name in files:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    assert (first / "images" / "00000000.png").read_bytes() != (other / "images" / "00000000.png").read_bytes()


def test_replaces_only_its_own_scene_and_only_with_overwrite(tmp_path):
    target = tmp_path / "scene"
    target.mkdir()
    (target / "keep.txt").write_text("x")
    for overwrite in (False, True):  # the user's folder: never replaced
        with pytest.raises(AarmvsError, match=r"holds no aarmvs output \(keep.txt\)"):
            generate_scene(target, options=TINY, overwrite=overwrite)
    assert (target / "keep.txt").exists()
    (target / "keep.txt").unlink()
    generate_scene(target, options=TINY)
    with pytest.raises(AarmvsError, match="holds a finished scene output; pass --overwrite"):
        generate_scene(target, options=TINY)
    (target / "pair.txt").write_text("changed")
    generate_scene(target, options=TINY, overwrite=True)
    assert (target / "pair.txt").read_text() != "changed"
    with pytest.raises(AarmvsError, match="views"):
        generate_scene(tmp_path / "bad", options=SynthOptions(views=1))
    assert not (tmp_path / "bad").exists()


def test_cli_writes_a_scene_and_reports_errors(tmp_path, capsys):
    assert cli_main(["synth", str(tmp_path / "s"), "--views", "3", "--size", "96x80", "--seed", "2"]) == 0
    assert "wrote" in capsys.readouterr().out and (tmp_path / "s" / "gt" / "points.ply").exists()
    assert cli_main(["synth", str(tmp_path / "s"), "--views", "3", "--size", "96x80"]) == 2
    assert "holds a finished scene output; pass --overwrite" in capsys.readouterr().err
    assert cli_main(["synth", str(tmp_path / "t"), "--size", "8x8"]) == 2
    assert "16x16" in capsys.readouterr().err


@pytest.mark.slow
def test_scene_has_a_thin_rod_and_a_low_texture_surface():
    model = build_scene_model(0)
    camera = camera_rig(7, (640, 512), 0)[3]
    view = render_view(model, camera)
    rod = view.object_ids == model.index("thin_rod")
    widths = rod.sum(axis=1)
    widths = widths[widths > 0]
    assert len(widths) > 100, "the rod spans many rows"
    assert 2 <= np.median(widths) <= 8, f"rod width {np.median(widths)} px"
    # Low texture: tiny colour change between neighbouring pixels, unlike a textured object.
    grey = view.image.astype(np.float64).mean(axis=2)

    def neighbour_change(name: str) -> float:
        region = view.object_ids == model.index(name)
        inner = region[1:-1, 1:-1] & region[2:, 1:-1] & region[:-2, 1:-1] & region[1:-1, 2:] & region[1:-1, :-2]
        step = np.abs(grey[1:-1, 2:] - grey[1:-1, 1:-1])
        assert inner.sum() > 2000, f"{name} is hardly visible"
        return float(step[inner].mean())

    assert neighbour_change("low_texture_box") < 0.7
    assert neighbour_change("box") > 3 * neighbour_change("low_texture_box")


@pytest.mark.slow
@pytest.mark.xdist_group(DEMO_GROUP)
def test_default_scene_renders_in_reasonable_time(request, tmp_path_factory):
    # CPU seconds of this process (every thread): the work the rendering costs, which a busy machine
    # does not change, unlike the wall time it waits for a core. Where this pytest run includes the
    # demo's tests, the demo's own render of the default scene is the one timed (it is made anyway).
    if demo_selected(request.session) and SYNTHETIC == dict(views=7, size=(640, 512), seed=0):
        run = demo_run_once(tmp_path_factory)
        root, elapsed = run.output / "synthetic_scene", run.scene_cpu_seconds
    else:
        root = tmp_path_factory.mktemp("default") / "full"
        start = time.process_time()
        generate_scene(root)
        elapsed = time.process_time() - start
    assert elapsed < 90.0, f"7 views at 640x512 took {elapsed:.1f} CPU seconds"
    assert len(read_pairs(root / "pair.txt")) == 7
    assert read_image(root / "images" / "00000006.png").shape == (512, 640, 3)


def test_synth_dot_overwrite_replaces_the_current_scene_and_leaves_nothing_beside_it(tmp_path, monkeypatch, capsys):
    scene = tmp_path / "scene"
    assert cli_main(["synth", str(scene), "--views", "3", "--size", "32x24"]) == 0
    first = (scene / "images" / "00000000.png").read_bytes()
    monkeypatch.chdir(scene)
    assert cli_main(["synth", ".", "--views", "3", "--size", "32x24", "--seed", "4", "--overwrite"]) == 0, \
        capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]  # no ``.scene.old-*`` or ``..old-*`` left
    assert (scene / "pair.txt").is_file() and (scene / "images" / "00000000.png").read_bytes() != first
