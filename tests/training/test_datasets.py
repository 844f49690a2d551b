"""Training data: the DTU scan splits, the DTU training layouts (flat and full) on the real 2-view
sample, camera scaling, masks, hypotheses and reversed copies."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.training.options import TrainConfig
from aarmvs.training.datasets import (
    DTU_TEST_SCANS,
    DTU_TRAIN_SCANS,
    DTU_VAL_SCANS,
    SampleOptions,
    TrainingSet,
    build_datasets,
    dtu_samples,
)
from tests.support import SHARED

DTU_2VIEW = SHARED / "data" / "dtu_train_2view"


@pytest.fixture(scope="module")
def dtu_2view() -> Path:
    if not (DTU_2VIEW / "depth_map_0000.pfm").is_file():
        pytest.skip("shared/data/dtu_train_2view is not available")
    return DTU_2VIEW


def test_dtu_splits_are_the_standard_79_18_22_disjoint_scans() -> None:
    train, val, test = set(DTU_TRAIN_SCANS), set(DTU_VAL_SCANS), set(DTU_TEST_SCANS)
    assert (len(train), len(val), len(test)) == (79, 18, 22)
    assert not (train & val or train & test or val & test)
    assert 24 in test and 3 in val and 2 in train
    # 79 scans x 49 views x 7 lightings: the paper's 27097 training samples.
    assert len(train) * 49 * 7 == 27097


def test_flat_dtu_sample_cameras_match_the_cam_files_at_160x128(dtu_2view: Path) -> None:
    from aarmvs.io.cams import read_cam

    samples = dtu_samples(dtu_2view, None, views=2, lightings=None)
    assert [s.name for s in samples] == ["dtu_train_2view/view00/light0", "dtu_train_2view/view01/light0"]
    camera = samples[0].views[0].camera
    cam = read_cam(dtu_2view / "00000000_cam.txt")
    # The cam file's intrinsics are for the 160x128 depth map; the 640x512 image has 4x them.
    assert (camera.width, camera.height) == (640, 512)
    np.testing.assert_allclose(camera.K[:2], 4 * cam.intrinsic[:2], rtol=1e-12)
    np.testing.assert_allclose(camera.resized(160, 128, "mvsnet").K, cam.intrinsic, rtol=1e-12)
    assert samples[0].depth_min == 425.0 and samples[0].depth_max == 935.0


def test_flat_dtu_item_is_geometrically_consistent(dtu_2view: Path) -> None:
    dataset = TrainingSet(dtu_samples(dtu_2view, None, views=2, lightings=[0]), SampleOptions())
    item = dataset[0]
    assert item["images"].shape == (2, 3, 128, 160) and item["images"].dtype == torch.float32
    # Standardised per channel.
    assert torch.allclose(item["images"].mean(dim=(2, 3)), torch.zeros(2, 3), atol=1e-4)
    assert int(item["mask"].sum()) == 16565  # every valid pixel lies in 425-935 mm (SOURCE.md)
    values = item["depth_values"]
    assert values.shape == (192,) and float(values[0]) == 425.0 and float(values[-1]) == 935.0
    # Back-project the reference ground truth, project into the source, compare with its ground truth.
    ref_proj, src_proj = item["projections"].double()
    depth = item["depth"].double()
    rows, cols = torch.nonzero(item["mask"], as_tuple=True)
    d = depth[rows, cols]
    pixels = torch.stack([cols * d, rows * d, d, torch.ones_like(d)])
    projected = src_proj @ torch.linalg.inv(ref_proj) @ pixels
    u, v = (projected[0] / projected[2]).round().long(), (projected[1] / projected[2]).round().long()
    inside = (u >= 0) & (u < 160) & (v >= 0) & (v < 128)
    source_depth = dataset[1]["depth"].double()[v[inside], u[inside]]
    both = source_depth > 0
    relative = ((projected[2][inside][both] - source_depth[both]).abs() / source_depth[both]).numpy()
    assert both.sum() > 10000
    assert np.median(relative) < 0.003 and np.mean(relative < 0.01) > 0.9


def _full_dtu_layout(root: Path, source: Path, scan: str = "scan2") -> Path:
    """The full MVSNet DTU training layout, built from the 2-view sample (all 7 lightings link to
    the one image)."""
    from aarmvs.io.pairs import write_pairs

    cams, rect, depths = root / "Cameras" / "train", root / "Rectified" / f"{scan}_train", root / "Depths" / f"{scan}_train"
    for folder in (cams, rect, depths):
        folder.mkdir(parents=True)
    for view in (0, 1):
        shutil.copy(source / f"{view:08d}_cam.txt", cams)
        os.symlink(source / f"depth_map_{view:04d}.pfm", depths / f"depth_map_{view:04d}.pfm")
        for light in range(7):
            os.symlink(source / f"rect_{view + 1:03d}_0_r5000.png", rect / f"rect_{view + 1:03d}_{light}_r5000.png")
    write_pairs(root / "Cameras" / "pair.txt", {0: [(1, 0.9)], 1: [(0, 0.9)]})
    return root


def test_full_dtu_layout_lightings_and_reversed_copies(dtu_2view: Path, tmp_path: Path) -> None:
    root = _full_dtu_layout(tmp_path / "dtu", dtu_2view)
    samples = dtu_samples(root, ["scan2"], views=2, lightings=None)
    assert len(samples) == 2 * 7
    assert samples[0].views[1].image_path.name == "rect_002_0_r5000.png"
    dataset = TrainingSet(samples, SampleOptions(num_depth=16, reversed_copies=True))
    assert len(dataset) == 28
    forward, backward = dataset[0]["depth_values"], dataset[14]["depth_values"]
    assert torch.equal(backward, forward.flip(0)) and float(backward[0]) == 935.0
    assert torch.equal(dataset[0]["images"], dataset[14]["images"])
    assert dataset.describe(14).endswith("(reversed hypotheses)")


def test_full_dtu_layout_names_a_missing_file(dtu_2view: Path, tmp_path: Path) -> None:
    root = _full_dtu_layout(tmp_path / "dtu", dtu_2view)
    (root / "Rectified" / "scan2_train" / "rect_002_5_r5000.png").unlink()
    with pytest.raises(AarmvsError, match="rect_002_5_r5000.png"):
        dtu_samples(root, ["scan2"], views=2, lightings=None)
    with pytest.raises(AarmvsError, match="scan9_train"):
        dtu_samples(root, ["scan9"], views=2, lightings=None)


def test_too_few_source_views_is_a_user_error(dtu_2view: Path) -> None:
    with pytest.raises(AarmvsError, match="source views"):
        dtu_samples(dtu_2view, None, views=3, lightings=None)


def test_build_datasets_from_a_config(dtu_2view: Path) -> None:
    config = TrainConfig(root=str(dtu_2view), num_views=2, val_lightings=[0], max_size=(80, 64), num_depths=8)
    train, val = build_datasets(config)
    assert len(train) == 2 and len(val) == 2
    item = train[1]
    assert item["images"].shape == (2, 3, 64, 80) and item["depth"].shape == (64, 80)
    assert item["depth_values"].shape == (8,)
    with pytest.raises(AarmvsError, match="lightings"):
        build_datasets(TrainConfig(root=str(dtu_2view), num_views=2, val_lightings=[3]))


@pytest.fixture(scope="module")
def synthetic_scene(tmp_path_factory) -> Path:
    from aarmvs.training.datasets import synthetic_scene_folders

    return synthetic_scene_folders(tmp_path_factory.mktemp("scenes"), 1, 3, (32, 24), 0)[0]


def test_synthetic_scene_samples_match_the_generated_ground_truth(synthetic_scene: Path) -> None:
    from aarmvs.io.pfm import read_pfm

    config = TrainConfig(layout="synthetic", root=str(synthetic_scene.parent), synthetic_scenes=1,
                         synthetic_views=3, synthetic_size=[32, 24], num_views=3, max_size=(32, 24), num_depths=8, seed=0)
    train, val = build_datasets(config)
    assert len(train) == 3 and len(val) == 3
    assert train.samples[0].depth_path.parent.parent.parent == synthetic_scene  # reused, not regenerated
    item = train[0]
    truth = read_pfm(synthetic_scene / "gt" / "depth" / "00000000.pfm")
    assert np.array_equal(item["depth"].numpy(), truth)
    assert train.samples[0].mask_path is not None
    # linear hypotheses over the cam file's range: depth_min + interval * (num_depth - 1)
    assert float(item["depth_values"][0]) == 425.0 and float(item["depth_values"][-1]) == 425.0 + 2.5 * 191


def test_blendedmvs_layout_uses_rendered_depths_and_inverse_depth(synthetic_scene: Path, tmp_path: Path) -> None:
    scene = tmp_path / "blended" / "scene_a"
    (scene / "blended_images").mkdir(parents=True)
    (scene / "rendered_depth_maps").mkdir()
    shutil.copytree(synthetic_scene / "cams", scene / "cams")
    shutil.copy(synthetic_scene / "pair.txt", scene / "cams" / "pair.txt")
    for path in (synthetic_scene / "images").iterdir():
        shutil.copy(path, scene / "blended_images" / path.name)
    for path in (synthetic_scene / "gt" / "depth").iterdir():
        shutil.copy(path, scene / "rendered_depth_maps" / path.name)
    config = TrainConfig(layout="blended", root=str(tmp_path / "blended"), num_views=3, max_size=(32, 24), num_depths=8)
    train, _ = build_datasets(config)
    assert [s.name for s in train.samples] == ["scene_a/view00", "scene_a/view01", "scene_a/view02"]
    values = train[0]["depth_values"].double().numpy()
    np.testing.assert_allclose(np.diff(1.0 / values), (1.0 / values[-1] - 1.0 / values[0]) / 7, rtol=1e-5)
    assert train.samples[0].mask_path is None
