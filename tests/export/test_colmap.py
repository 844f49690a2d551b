"""``aarmvs export --format colmap`` on a reconstructed generated scene, read back with pycolmap and by COLMAP's fusion."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest

from aarmvs.cli import main
from aarmvs.export.colmap import read_colmap_array, write_colmap_array
from aarmvs.io.images import read_image
from aarmvs.io.pfm import read_pfm
from aarmvs.io.ply import read_ply
from aarmvs.io.reconstruction import read_reconstruction

pycolmap = pytest.importorskip("pycolmap", reason="pip install 'aarmvs[colmap]'")


@pytest.fixture(scope="module")
def workspace(fast_reconstruction, tmp_path_factory) -> Path:
    target = tmp_path_factory.mktemp("colmap") / "workspace"
    assert main(["export", str(fast_reconstruction.output), "--format", "colmap", "-o", str(target)]) == 0
    return target


def _read_vis(path: Path) -> list[list[int]]:
    data = path.read_bytes()
    (count,), offset, visibility = struct.unpack_from("<Q", data), 8, []
    for _ in range(count):
        (n,) = struct.unpack_from("<I", data, offset)
        visibility.append(list(struct.unpack_from(f"<{n}I", data, offset + 4)))
        offset += 4 + 4 * n
    assert offset == len(data)
    return visibility


@pytest.mark.slow
def test_pycolmap_reads_every_image_camera_and_depth_map(fast_reconstruction, workspace: Path) -> None:
    out = fast_reconstruction.output
    ours = read_reconstruction(out)
    model = pycolmap.Reconstruction(str(workspace / "sparse"))
    assert model.num_images() == len(ours.views) == 5 and model.num_points3D() > 1000
    by_name = {image.name: image for image in model.images.values()}
    for view in ours.views.values():
        name = f"{view.name}.png"
        image = by_name[name]
        camera = model.cameras[image.camera_id]
        assert camera.model.name == "PINHOLE" and (camera.width, camera.height) == view.camera.size
        assert np.allclose(camera.calibration_matrix(), view.camera.K)
        pose = image.cam_from_world().matrix()
        assert np.allclose(pose[:, :3], view.camera.R, atol=1e-9) and np.allclose(pose[:, 3], view.camera.t)
        assert np.array_equal(read_image(workspace / "images" / name), read_image(view.image_path))

        depth_map = pycolmap.DepthMap()
        depth_map.read(str(workspace / "stereo" / "depth_maps" / f"{name}.geometric.bin"))
        exported = depth_map.to_array()
        raw = read_pfm(out / "depth" / f"{view.name}.pfm")
        kept = read_image(out / "masks" / f"{view.name}.png")[..., 0] > 127
        assert exported.shape == (view.camera.height, view.camera.width)
        assert np.array_equal(exported[kept], raw[kept]) and np.all(exported[~kept] == 0) and kept.mean() > 0.3

        normals = read_colmap_array(workspace / "stereo" / "normal_maps" / f"{name}.geometric.bin")
        lengths = np.linalg.norm(normals[kept], axis=1)
        assert np.allclose(lengths, 1.0, atol=1e-4) and np.all(normals[~kept] == 0)
        rays = view.camera.world_to_camera(view.camera.backproject(np.where(kept, raw, 1.0)))[kept]
        assert np.all(np.sum(normals[kept] * rays, axis=1) < 0)  # facing the camera, as COLMAP's
    header = (workspace / "stereo" / "depth_maps" / "00000000.png.geometric.bin").read_bytes()[:10]
    assert header == b"160&128&1&"
    patch_match = (workspace / "stereo" / "patch-match.cfg").read_text().splitlines()
    assert patch_match[0] == "00000000.png" and "00000001.png" in patch_match[1] and len(patch_match) == 10


@pytest.mark.slow
def test_fused_cloud_visibility_and_colmaps_own_fusion(fast_reconstruction, workspace: Path) -> None:
    from scipy.spatial import cKDTree

    out = fast_reconstruction.output
    assert (workspace / "fused.ply").read_bytes() == (out / "fused.ply").read_bytes()
    visibility = _read_vis(workspace / "fused.ply.vis")
    cloud = read_ply(out / "fused.ply")
    assert len(visibility) == len(cloud)
    assert all(0 <= i < 5 for images in visibility for i in images)
    assert np.mean([len(images) >= 2 for images in visibility]) > 0.9

    options = pycolmap.StereoFusionOptions()  # COLMAP's defaults: 5 pixels, 2 px, 1% depth, 10 degrees normals
    options.num_threads = 1
    pycolmap.stereo_fusion(str(workspace / "colmap_fused.ply"), str(workspace), options=options, output_type="PLY")
    colmap_points = read_ply(workspace / "colmap_fused.ply").points
    truth = read_ply(fast_reconstruction.scene / "gt" / "points.ply").points
    radius = np.linalg.norm(truth.max(axis=0) - truth.min(axis=0)) / 2
    assert len(colmap_points) > 500  # about 1,100; 39 when the normal maps' channels are interleaved
    assert np.median(cKDTree(cloud.points).query(colmap_points)[0]) < 0.005 * radius

    # COLMAP's Poisson mesher takes the workspace's fused.ply (its default trim of 10 is for larger clouds).
    poisson = pycolmap.PoissonMeshingOptions()
    poisson.depth, poisson.trim, poisson.num_threads = 7, 5.0, 1
    pycolmap.poisson_meshing(str(workspace / "fused.ply"), str(workspace / "poisson.ply"), poisson)
    header = (workspace / "poisson.ply").read_bytes()[:200].decode("ascii", "replace")
    assert int(re.search(r"element vertex (\d+)", header).group(1)) > 1000


def test_visibility_records_list_each_points_images_in_order(tmp_path: Path) -> None:
    from aarmvs.export.colmap import write_vis

    seen = [np.array([0, 2, 3]), np.array([], np.int64), np.array([3, 0])]
    write_vis(tmp_path / "v.vis", seen, 5)
    assert _read_vis(tmp_path / "v.vis") == [[0, 2], [], [0], [0, 2], []]


def test_array_format_round_trip_and_errors(tmp_path: Path, capsys) -> None:
    normals = np.random.default_rng(0).standard_normal((3, 4, 3)).astype(np.float32)
    write_colmap_array(tmp_path / "n.bin", normals)
    data = (tmp_path / "n.bin").read_bytes()
    assert data.startswith(b"4&3&3&")
    assert np.array_equal(np.frombuffer(data[6:], "<f4")[:12], normals[..., 0].ravel())  # channel planes
    assert np.array_equal(read_colmap_array(tmp_path / "n.bin"), normals)
    depth = np.arange(12, dtype=np.float32).reshape(3, 4)
    write_colmap_array(tmp_path / "d.bin", depth)
    read_back = pycolmap.DepthMap()
    read_back.read(str(tmp_path / "d.bin"))
    assert np.array_equal(read_back.to_array(), depth)

    assert main(["export", str(tmp_path / "nothing"), "--format", "colmap", "-o", str(tmp_path / "ws")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "ws").exists()
