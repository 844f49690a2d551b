"""Importers: IDR/NeuS (real DTU scan 24), Middlebury (real temple/dino), COLMAP (synthetic, text+binary)."""

import logging
from pathlib import Path

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.io.images import write_image
from aarmvs.io.importers.convert import detect_format, import_scene, load_source
from aarmvs.io.importers.colmap import (
    ColmapCamera,
    ColmapImage,
    ColmapModel,
    ColmapPoint,
    quaternion_to_rotation,
    read_model,
    rotation_to_quaternion,
    write_model,
)
from aarmvs.io.importers.options import ImportOptions
from aarmvs.io.scene import read_scene
from tests.support import SHARED

DATA = SHARED / "data"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data {path.name} not available")
    return path


def _look_at(center: np.ndarray, target: np.ndarray, up=np.array([0.0, 0.0, 1.0])) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera R, t of a camera at ``center`` looking at ``target`` (y down in the image)."""
    forward = (target - center) / np.linalg.norm(target - center)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    return R, -R @ center


# IDR / NeuS ------------------------------------------------------------------------------------------------
def test_idr_geometry_matches_mvsnet_cams_and_computed_ranges_cover_the_object():
    src, reference = _need(DATA / "dtu_scan24"), read_scene(_need(DATA / "dtu_scan24_mvsnet"))
    scene = load_source(src)  # no options: range from scale_mat, pairs from geometry
    assert scene.view_ids == list(range(49))
    for k in scene.view_ids:
        ours, theirs = scene.views[k].camera, reference.views[k].camera
        assert ours.size == (1600, 1200)
        for a, b in ((ours.K, theirs.K), (ours.R, theirs.R), (ours.t, theirs.t)):
            assert np.allclose(a, b, rtol=1e-4, atol=1e-4 * np.abs(b).max())
        view = scene.views[k]
        # DTU objects lie in the standard 425-935 mm; the sphere range must hold the sphere centre.
        assert 330 < view.depth_min < 520 and 850 < view.depth_max < 1100 and view.num_depth == 192
        assert view.depth_min + 191 * view.depth_interval == pytest.approx(view.depth_max)
    # Geometric view selection agrees with the standard DTU list on most of the top 5.
    overlap = [len({s for s, _ in scene.pairs[k][:5]} & {s for s, _ in reference.pairs[k][:5]}) for k in range(49)]
    assert np.mean(overlap) >= 4.0


def test_idr_object_masks_import_with_the_scene(tmp_path):
    import shutil

    from aarmvs.io.images import read_image
    from aarmvs.io.masks import read_mask

    src = _need(DATA / "dtu_scan24")
    small = tmp_path / "idr"
    (small / "images").mkdir(parents=True)
    (small / "mask").mkdir()
    with np.load(src / "cameras_sphere.npz") as data:  # views 0-2 of scan 24, renumbered as IDR expects
        arrays = {f"{kind}_{k}": data[f"{kind}_{k}"] for kind in ("world_mat", "scale_mat") for k in range(3)}
    np.savez(small / "cameras_sphere.npz", **arrays)
    for k in range(3):
        shutil.copy(src / "images" / f"{k:06d}.png", small / "images" / f"{k:06d}.png")
        shutil.copy(src / "mask" / f"{k:03d}.png", small / "mask" / f"{k:03d}.png")  # 000.png for 000000.png
    out = tmp_path / "out"
    import_scene(small, out)
    for k in range(3):
        written = np.asarray(read_image(out / "masks" / f"{k:08d}.png"))
        assert set(np.unique(written)) <= {0, 255}
        assert np.array_equal(read_mask(out / "masks" / f"{k:08d}.png", (1600, 1200)), read_mask(src / "mask" / f"{k:03d}.png"))
    # The object's bounding sphere is the scene's region of interest: every mask's object pixel ray meets it.
    from aarmvs.pipeline.fusion.roi import auto_roi

    roi = auto_roi(out)
    assert roi is not None and "scale_mat" in roi.source and np.allclose(roi.axes, np.eye(3))
    reference = read_scene(_need(DATA / "dtu_scan24_mvsnet"))
    for k in range(3):
        camera, keep = reference.views[k].camera, read_mask(src / "mask" / f"{k:03d}.png")
        rows, columns = np.nonzero(keep[::40, ::40])
        pixels = np.stack([columns * 40, rows * 40, np.ones_like(rows)], axis=1).astype(np.float64)
        rays = (camera.R.T @ np.linalg.inv(camera.K) @ pixels.T).T  # world directions, camera z = 1
        depths = np.linspace(425.0, 935.0, 200)  # DTU's object range
        along = camera.center + depths[None, :, None] * rays[:, None, :]  # camera depth d on each ray
        hits = roi.contains(along.reshape(-1, 3)).reshape(len(rays), -1).any(axis=1)
        assert hits.mean() > 0.99, hits.mean()
    (small / "mask" / "001.png").unlink()
    with pytest.raises(AarmvsError, match="none for 000001.png|no mask for 000001.png"):
        import_scene(small, tmp_path / "out2")


def test_idr_without_scale_mat_needs_a_depth_range(tmp_path):
    camera = Camera(np.array([[60.0, 0, 31.5], [0, 60, 23.5], [0, 0, 1]]), np.eye(3), [0, 0, 5.0], 64, 48)
    matrices = {}
    for k in range(3):
        write_image(tmp_path / "image" / f"{k:06d}.png", np.zeros((48, 64, 3), np.uint8))
        moved = Camera(camera.K, camera.R, camera.t + [0.2 * k, 0, 0], 64, 48)
        matrices[f"world_mat_{k}"] = moved.projection * 3.0  # defined up to scale
    np.savez(tmp_path / "cameras.npz", **matrices)
    with pytest.raises(AarmvsError, match=r"no depth range known for .*pass --depth-min and --depth-max"):
        load_source(tmp_path)
    scene = load_source(tmp_path, ImportOptions(depth_min=4.0, depth_max=6.0, num_depth=64))
    assert np.allclose(scene.views[2].camera.t, [0.4, 0, 5.0]) and np.allclose(scene.views[2].camera.K, camera.K)
    assert (scene.views[0].depth_min, scene.views[0].depth_max, scene.views[0].num_depth) == (4.0, 6.0, 64)
    # Principal-ray view selection: view 2 (about 4.6 degrees away) beats view 1 (about 2.3).
    assert scene.sources(0, 2) == [2, 1]


def test_idr_image_count_mismatch(tmp_path):
    write_image(tmp_path / "images" / "a.png", np.zeros((4, 4, 3), np.uint8))
    np.savez(tmp_path / "cameras_sphere.npz", world_mat_0=np.eye(4), world_mat_1=np.eye(4))
    with pytest.raises(AarmvsError, match="cameras_sphere.npz: has 2 world_mat_i entries for 1 images"):
        load_source(tmp_path)


# Middlebury ------------------------------------------------------------------------------------------------
def test_middlebury_temple(tmp_path):
    src = _need(DATA / "middlebury_templeSR")
    scene = import_scene(src, tmp_path / "temple")
    back = read_scene(tmp_path / "temple")
    assert back.view_ids == list(range(16)) and back.views[0].camera.size == (640, 480)
    first = (src / "templeSR_par.txt").read_text().splitlines()[1].split()
    assert np.allclose(back.views[0].camera.K.ravel(), [float(v) for v in first[1:10]])
    assert np.allclose(back.views[0].camera.R.ravel(), [float(v) for v in first[10:19]])
    assert np.allclose(back.views[0].camera.t, [float(v) for v in first[19:22]])
    # README box depth range over all views is 0.4856-0.6499 (SOURCE.md), widened by 5 %.
    assert min(v.depth_min for v in back.views.values()) == pytest.approx(0.4856 * 0.95, abs=2e-4)
    assert max(v.depth_max for v in back.views.values()) == pytest.approx(0.6499 * 1.05, abs=2e-4)
    # The best source of each view is one of its two nearest viewing directions.
    centre = np.array([-0.022357, 0.10181, 0.0251455])
    directions = np.stack([v.camera.center - centre for v in back.views.values()])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for k in back.view_ids:
        nearest = np.argsort(-(directions @ directions[k]))[1:3]
        assert back.sources(k, 1)[0] in nearest
    assert scene.pairs == back.pairs


def test_middlebury_dino_with_given_range(tmp_path):
    src = _need(DATA / "middlebury_dinoSR")
    scene = load_source(src / "dinoSR_par.txt", ImportOptions(depth_min=0.55, depth_interval=0.001))
    assert len(scene.views) == 16
    assert all((v.depth_min, v.depth_interval, v.num_depth) == (0.55, 0.001, None) for v in scene.views.values())


def test_middlebury_bad_par_file(tmp_path):
    (tmp_path / "x_par.txt").write_text("2\nx0001.png 1 0 0 0 1 0 0 0 1 1 0 0 0 1 0 0 0 1 0 0\n")
    with pytest.raises(AarmvsError, match=r"x_par.txt: line 1 says 2 images, found 1"):
        load_source(tmp_path)


# COLMAP ----------------------------------------------------------------------------------------------------
ANGLES = [0.0, 5.0, 12.0, 2.0, 45.0, 90.0]  # camera positions on a circle, in degrees


def _synthetic_colmap(root: Path, distorted: bool = False) -> tuple[ColmapModel, list[Camera]]:
    """Six cameras on a circle of radius 4 around random points near the origin, 64x48 images."""
    rng = np.random.default_rng(7)
    xyz = rng.uniform(-0.5, 0.5, size=(400, 3))
    cameras = {
        1: ColmapCamera(1, "PINHOLE", 64, 48, np.array([70.0, 72.0, 31.5, 23.5])),
        2: ColmapCamera(2, "SIMPLE_RADIAL", 64, 48, np.array([71.0, 32.0, 24.0, 0.05 if distorted else 0.0])),
    }
    truth, images = [], {}
    tracks = {i: [] for i in range(len(xyz))}
    for k, angle in enumerate(ANGLES):
        a = np.radians(angle)
        R, t = _look_at(4.0 * np.array([np.cos(a), np.sin(a), 0.3]), np.zeros(3))
        colmap_camera = cameras[1 + k % 2]
        camera = Camera(colmap_camera.intrinsic(), R, t, 64, 48)
        truth.append(camera)
        uv, z = camera.project(xyz)
        inside = np.flatnonzero((uv[:, 0] > 0) & (uv[:, 0] < 63) & (uv[:, 1] > 0) & (uv[:, 1] < 47) & (z > 0))
        image_id = 10 + k  # ids unrelated to name order
        for index, point in enumerate(inside):
            tracks[point].append((image_id, index))
        name = f"img_{5 - k}.png"  # name order is the reverse of k
        images[image_id] = ColmapImage(image_id, rotation_to_quaternion(R), t, colmap_camera.id, name,
                                       uv[inside], inside.astype(np.int64) + 100)  # fmt: skip
        write_image(root / "images" / name, np.full((48, 64, 3), 40 * k, np.uint8))
    points = {
        i + 100: ColmapPoint(i + 100, xyz[i], np.array([i % 256, 7, 9], np.uint8), 0.5,
                             np.array([a for a, _ in tracks[i]], np.int64),
                             np.array([b for _, b in tracks[i]], np.int64))
        for i in range(len(xyz)) if tracks[i]
    }  # fmt: skip
    return ColmapModel(cameras, images, points), truth


def _assert_same_model(a: ColmapModel, b: ColmapModel) -> None:
    assert a.cameras.keys() == b.cameras.keys() and a.images.keys() == b.images.keys()
    assert a.points.keys() == b.points.keys()
    for k in a.cameras:
        x, y = a.cameras[k], b.cameras[k]
        assert (x.model, x.width, x.height) == (y.model, y.width, y.height)
        assert np.array_equal(a.cameras[k].params, b.cameras[k].params)
    for k in a.images:
        x, y = a.images[k], b.images[k]
        assert (x.name, x.camera_id) == (y.name, y.camera_id)
        assert np.array_equal(x.qvec, y.qvec) and np.array_equal(x.tvec, y.tvec)
        assert np.array_equal(x.xys, y.xys) and np.array_equal(x.point3d_ids, y.point3d_ids)
    for k in a.points:
        p, q = a.points[k], b.points[k]
        assert np.array_equal(p.xyz, q.xyz) and np.array_equal(p.rgb, q.rgb) and p.error == q.error
        assert np.array_equal(p.image_ids, q.image_ids) and np.array_equal(p.point2d_idxs, q.point2d_idxs)


def test_quaternions_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        assert np.allclose(rotation_to_quaternion(quaternion_to_rotation(q)), q)
    assert np.allclose(quaternion_to_rotation([0.0, 0.0, 0.0, 1.0]), np.diag([-1.0, -1.0, 1.0]))


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_model_round_trip(tmp_path, binary):
    model, _ = _synthetic_colmap(tmp_path)
    write_model(tmp_path / "sparse" / "0", model, binary=binary)
    assert (tmp_path / "sparse" / "0" / ("cameras.bin" if binary else "cameras.txt")).exists()
    _assert_same_model(model, read_model(tmp_path / "sparse" / "0"))


def test_colmap_import_text_and_binary_agree_with_the_truth(tmp_path):
    model, truth = _synthetic_colmap(tmp_path)
    write_model(tmp_path / "sparse" / "0", model, binary=False)
    write_model(tmp_path / "bin" / "sparse", model, binary=True)
    (tmp_path / "bin" / "images").symlink_to(tmp_path / "images")
    assert detect_format(tmp_path) == "colmap" and detect_format(tmp_path / "bin") == "colmap"
    text_scene = import_scene(tmp_path, tmp_path / "out")
    binary_scene = load_source(tmp_path / "bin")
    scene = read_scene(tmp_path / "out")
    for k, camera in enumerate(truth):
        view = scene.views[5 - k]  # views follow image-name order
        assert view.image_path.name == f"{5 - k:08d}.png"
        assert np.allclose(view.camera.K, camera.K) and np.allclose(view.camera.R, camera.R, atol=1e-12)
        assert np.allclose(view.camera.t, camera.t, atol=1e-12)
        depths = np.sort(camera.world_to_camera(np.array([p.xyz for p in model.points.values()
                                                          if 10 + k in p.image_ids]))[:, 2])  # fmt: skip
        near, far = np.percentile(depths, [1, 99])
        assert view.depth_min == pytest.approx(near * 0.8) and view.depth_max == pytest.approx(far * 1.2)
    assert text_scene.pairs == binary_scene.pairs == scene.pairs
    # The score peaks at 5 degrees and falls slower above: from 0 degrees (view 5) the order is 5, 12, 2.
    assert scene.sources(5, 3) == [4, 3, 2]
    assert scene.sources(0, 10)[0] == 1  # 90 degrees: its nearest is the 45-degree camera


def test_colmap_distortion_warns(tmp_path, caplog):
    model, _ = _synthetic_colmap(tmp_path, distorted=True)
    write_model(tmp_path / "sparse", model, binary=True)
    with caplog.at_level(logging.WARNING):
        load_source(tmp_path)
    assert "must be undistorted" in caplog.text


def test_colmap_image_without_points_needs_a_range(tmp_path):
    model, _ = _synthetic_colmap(tmp_path)
    first = model.images[10]
    model.images[10] = ColmapImage(first.id, first.qvec, first.tvec, first.camera_id, first.name)
    for point in model.points.values():  # a valid model: no track names the image's dropped points
        kept = point.image_ids != 10
        point.image_ids, point.point2d_idxs = point.image_ids[kept], point.point2d_idxs[kept]
    write_model(tmp_path / "sparse", model, binary=False)
    with pytest.raises(AarmvsError, match=r"no depth range known for .*img_5.png sees 0 sparse points"):
        load_source(tmp_path)
    scene = load_source(tmp_path, ImportOptions(depth_min=2.0, depth_max=6.0))
    assert scene.views[5].depth_max == 6.0


def test_colmap_truncated_binary(tmp_path):
    model, _ = _synthetic_colmap(tmp_path)
    folder = write_model(tmp_path / "sparse", model, binary=True)
    data = (folder / "images.bin").read_bytes()
    (folder / "images.bin").write_bytes(data[:-7])
    with pytest.raises(AarmvsError, match="sparse: malformed COLMAP binary model"):
        load_source(tmp_path)


def test_unknown_format(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(AarmvsError, match="unknown scene format"):
        detect_format(tmp_path)
    with pytest.raises(AarmvsError, match="does not exist"):
        detect_format(tmp_path / "missing")


def test_given_pairs_are_checked(tmp_path):
    model, _ = _synthetic_colmap(tmp_path)
    write_model(tmp_path / "sparse", model, binary=False)
    (tmp_path / "pair.txt").write_text("1\n0\n1 9 1.0\n")
    with pytest.raises(AarmvsError, match="pair.txt: line 3 names view 9, which the imported scene does not have"):
        load_source(tmp_path, ImportOptions(pairs=tmp_path / "pair.txt"))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (ImportOptions(depth_min=1.0), "exactly one of --depth-interval or --depth-max"),
        (ImportOptions(depth_min=1.0, depth_interval=0.1, depth_max=2.0), "exactly one of"),
        (ImportOptions(depth_min=2.0, depth_max=1.0), "must exceed"),
        (ImportOptions(num_depth=1), "--num-depth must be at least 2"),
        (ImportOptions(format="nerf"), "unknown import format"),
        (ImportOptions(depth_min=-1.0, depth_max=1.0), "non-negative"),
    ],
)
def test_options_validate(options, message):
    with pytest.raises(AarmvsError, match=message):
        options.validate()


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_files_interoperate_with_pycolmap(tmp_path, binary):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap (optional extra aarmvs[colmap]) not installed")
    model, truth = _synthetic_colmap(tmp_path)
    write_model(tmp_path / "ours", model, binary=binary)
    reconstruction = pycolmap.Reconstruction(str(tmp_path / "ours"))
    assert reconstruction.num_images() == 6 and reconstruction.num_points3D() == len(model.points)
    pose = reconstruction.images[10].cam_from_world()
    assert np.allclose(pose.rotation.matrix(), truth[0].R) and np.allclose(pose.translation, truth[0].t)
    (tmp_path / "theirs").mkdir()
    (reconstruction.write_binary if binary else reconstruction.write_text)(str(tmp_path / "theirs"))
    _assert_same_model(model, read_model(tmp_path / "theirs"))


@pytest.mark.parametrize("camera_line", ["1 PINHOLE 64 abc 1 2 3", "1 PINHOLE 64 48 1 2 3"])
def test_colmap_malformed_text_is_one_line_error(tmp_path, camera_line):
    (tmp_path / "cameras.txt").write_text(camera_line + "\n")
    (tmp_path / "images.txt").write_text("")
    (tmp_path / "points3D.txt").write_text("")
    with pytest.raises(AarmvsError, match=r"malformed COLMAP text model \(.*Check failed") as caught:
        read_model(tmp_path)
    assert "\n" not in str(caught.value)


def test_colmap_model_writing_leaves_no_staging_folder(tmp_path):
    model, _ = _synthetic_colmap(tmp_path)
    folder = write_model(tmp_path / "sparse", model, binary=True)
    assert sorted(p.name for p in folder.iterdir()) == ["cameras.bin", "frames.bin", "images.bin", "points3D.bin",
                                                       "rigs.bin"]


def test_import_checks_its_options_once(tmp_path, monkeypatch):
    camera = Camera(np.array([[60.0, 0, 31.5], [0, 60, 23.5], [0, 0, 1]]), np.eye(3), [0, 0, 5.0], 64, 48)
    matrices = {}
    for k in range(3):
        write_image(tmp_path / "src" / "image" / f"{k:06d}.png", np.zeros((48, 64, 3), np.uint8))
        matrices[f"world_mat_{k}"] = Camera(camera.K, camera.R, camera.t + [0.2 * k, 0, 0], 64, 48).projection
    np.savez(tmp_path / "src" / "cameras.npz", **matrices)
    calls = []
    validate = ImportOptions.validate
    monkeypatch.setattr(ImportOptions, "validate", lambda self: calls.append(self) or validate(self))
    options = ImportOptions(depth_min=4.0, depth_max=6.0)
    scene = import_scene(tmp_path / "src", tmp_path / "out", options)
    assert len(calls) == 1 and len(scene.views) == 3
