"""Reports end to end: `aarmvs evaluate` and evaluate_reconstruction write JSON, CSV, PNG and PLY files."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
from PIL import Image
from scipy.io import savemat

from aarmvs.cli import main
from aarmvs.evaluation.evaluate import evaluate_reconstruction, find_ground_truth
from aarmvs.io.pfm import read_pfm, write_pfm
from aarmvs.io.ply import read_ply, write_ply

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_valid_png(path) -> None:
    assert path.read_bytes()[:8] == PNG_SIGNATURE, path
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        assert image.size[0] > 200 and image.size[1] > 100


def two_planes(count: int = 60, spacing: float = 0.01) -> np.ndarray:
    coordinates = np.arange(count) * spacing
    x, y = np.meshgrid(coordinates, coordinates, indexing="ij")
    plane = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    return np.concatenate([plane, plane + [0, 0, 0.5]])


def test_generic_point_cloud_report(tmp_path):
    gt = two_planes()
    write_ply(tmp_path / "gt.ply", gt, dtype=np.float64)
    write_ply(tmp_path / "pred.ply", gt + [0, 0, 0.003], dtype=np.float64)
    out = tmp_path / "report"
    arguments = ["evaluate", str(tmp_path / "pred.ply"), "--gt", str(tmp_path / "gt.ply"), "-o", str(out)]
    assert main(arguments + ["--threshold", "0.005"]) == 0
    report = json.loads((out / "report.json").read_text())
    metrics = report["point_cloud"]["metrics"]
    assert report["point_cloud"]["protocol"] == "generic"
    assert metrics["accuracy"] == pytest.approx(0.003) and metrics["completeness"] == pytest.approx(0.003)
    assert metrics["fscore"] == 1.0 and metrics["threshold"] == 0.005
    assert report["settings"]["point_cloud"]["threshold"] == 0.005
    for name in ("plots/distance_histogram.png", "plots/precision_recall.png"):
        assert_valid_png(out / name)
    coloured = read_ply(out / "errors_pred.ply")
    assert len(coloured) == len(gt) and coloured.colors is not None
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    fscore_row = next(row for row in rows if row["metric"] == "fscore")
    assert float(fscore_row["value"]) == 1.0 and fscore_row["section"] == "point_cloud:generic"


def test_generic_fscore_counts_every_area_once(tmp_path):
    # The ground truth samples its second plane 16x more densely (as points unprojected from depth maps
    # crowd where cameras look closely); the prediction covers only the first plane.
    sparse = two_planes()[:3600]
    fine = np.arange(240) * 0.0025 + 0.001
    x, y = np.meshgrid(fine, fine, indexing="ij")
    dense = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.5)], axis=1)
    write_ply(tmp_path / "gt.ply", np.concatenate([sparse, dense]), dtype=np.float64)
    write_ply(tmp_path / "pred.ply", sparse + [0, 0, 0.001], dtype=np.float64)
    arguments = ["evaluate", str(tmp_path / "pred.ply"), "--gt", str(tmp_path / "gt.ply"), "--threshold", "0.02",
                 "--no-plots", "--no-ply"]
    assert main(arguments + ["-o", str(tmp_path / "thinned")]) == 0
    metrics = json.loads((tmp_path / "thinned" / "report.json").read_text())["point_cloud"]["metrics"]
    # Voxels of 0.01 (tau / 2): 60 x 60 of the first plane, 61 x 61 of the second.
    assert metrics["area_weighting"] == "voxel" and metrics["voxel_size"] == pytest.approx(0.01)
    assert metrics["gt_points_used"] == 3600 + 61 * 61
    assert metrics["precision"] == 1.0 and metrics["recall"] == pytest.approx(3600 / (3600 + 61 * 61))
    assert main(arguments + ["--area-weighting", "none", "-o", str(tmp_path / "raw")]) == 0
    raw = json.loads((tmp_path / "raw" / "report.json").read_text())["point_cloud"]["metrics"]
    assert raw["area_weighting"] == "none" and raw["voxel_size"] is None
    assert raw["recall"] == pytest.approx(3600 / (3600 + 240 * 240))


def test_dtu_report_through_the_cli(tmp_path):
    box = np.array([[0.0, 0, 0], [40, 40, 40]])
    savemat(tmp_path / "ObsMask1_10.mat", {"ObsMask": np.ones((41, 41, 41), bool), "BB": box, "Res": 1.0})
    savemat(tmp_path / "Plane1.mat", {"P": np.array([0.0, 0.0, 1.0, -1.0])})
    x, y = np.meshgrid(np.arange(1.0, 11.0), np.arange(1.0, 11.0), indexing="ij")
    gt = np.stack([x.ravel(), y.ravel(), np.full(x.size, 2.0)], axis=1)
    write_ply(tmp_path / "stl001_total.ply", gt)
    write_ply(tmp_path / "pred.ply", gt + [0, 0, 0.25])
    out = tmp_path / "report"
    code = main([
        "evaluate", str(tmp_path / "pred.ply"), "--gt", str(tmp_path / "stl001_total.ply"), "-o", str(out),
        "--dtu-mask", str(tmp_path / "ObsMask1_10.mat"), "--dtu-plane", str(tmp_path / "Plane1.mat"),
    ])
    assert code == 0
    section = json.loads((out / "report.json").read_text())["point_cloud"]
    assert section["protocol"] == "dtu" and section["unit"] == "mm"
    assert section["metrics"]["accuracy"] == pytest.approx(0.25, rel=1e-6)
    assert section["metrics"]["overall"] == pytest.approx(0.25, rel=1e-6)
    assert_valid_png(out / "plots" / "distance_histogram.png")
    assert (out / "errors_gt.ply").is_file()


def test_tanks_report_with_crop_and_alignment(tmp_path):
    gt = two_planes(80, 0.005)
    shift = np.eye(4)
    shift[:3, 3] = [0.1, 0.2, 0.3]
    np.savetxt(tmp_path / "align.txt", shift)
    (tmp_path / "crop.json").write_text(json.dumps({
        "axis_min": -0.1, "axis_max": 0.6, "orthogonal_axis": "Z", "class_name": "SelectionPolygonVolume",
        "bounding_polygon": [[-0.1, -0.1, 0], [0.5, -0.1, 0], [0.5, 0.5, 0], [-0.1, 0.5, 0]],
    }))
    write_ply(tmp_path / "gt.ply", gt, dtype=np.float64)
    write_ply(tmp_path / "pred.ply", gt - [0.1, 0.2, 0.3], dtype=np.float64)
    out = tmp_path / "report"
    code = main([
        "evaluate", str(tmp_path / "pred.ply"), "--gt", str(tmp_path / "gt.ply"), "-o", str(out), "--tau", "0.01",
        "--tanks-crop", str(tmp_path / "crop.json"), "--tanks-align", str(tmp_path / "align.txt"),
    ])
    assert code == 0
    metrics = json.loads((out / "report.json").read_text())["point_cloud"]["metrics"]
    assert metrics["fscore"] == pytest.approx(1.0) and len(metrics["curves"]["precision"]) == 500
    assert_valid_png(out / "plots" / "precision_recall.png")


def test_user_errors_are_one_line_with_exit_code_two(tmp_path, capsys):
    write_ply(tmp_path / "pred.ply", two_planes(5))
    code = main(["evaluate", str(tmp_path / "pred.ply"), "--gt", str(tmp_path / "gt.ply"), "-o", str(tmp_path / "r")])
    assert code == 2
    assert "gt.ply" in capsys.readouterr().err
    code = main(["evaluate", str(tmp_path / "pred.ply"), "--gt", str(tmp_path / "pred.ply"), "-o", str(tmp_path / "r"),
                 "--dtu-mask", str(tmp_path / "pred.ply")])
    assert code == 2
    assert "plane" in capsys.readouterr().err


@pytest.mark.slow
def test_reconstruction_report_on_a_synthetic_scene(tmp_path):
    from aarmvs.synthetic.scene import generate_scene

    scene = generate_scene(tmp_path / "scene", views=3, size=(160, 128), seed=0)
    output = tmp_path / "output"
    (output / "depth").mkdir(parents=True)
    for view in range(3):
        gt = read_pfm(scene / "gt" / "depth" / f"{view:08d}.pfm")
        pred = np.where(gt > 0, gt + 1.0, 0.0).astype(np.float32)
        if view == 2:
            pred = np.ascontiguousarray(pred[::2, ::2])  # half resolution: resampled
        write_pfm(output / "depth" / f"{view:08d}.pfm", pred)
    cloud = read_ply(scene / "gt" / "points.ply").points
    write_ply(output / "fused.ply", cloud + [0.0, 0.0, 0.5])
    truth = find_ground_truth(scene)
    assert truth["depth"] == scene / "gt" / "depth" and truth["cloud"] == scene / "gt" / "points.ply"

    report = evaluate_reconstruction(output, scene, tmp_path / "report")
    views = report["depth"]["views"]
    assert views[0]["mean_abs_error"] == pytest.approx(1.0, abs=1e-3) and views[0]["completeness"] == 1.0
    assert views[0]["abs_within_2"] == 1.0 and not views[0]["resampled_nearest"]
    assert views[2]["resampled_nearest"] and report["depth"]["warnings"]
    assert report["point_cloud"]["metrics"]["accuracy"] <= 0.5 + 1e-4
    files = tmp_path / "report"
    for name in ("depth_error_histogram.png", "depth_00000000.png", "distance_histogram.png"):
        assert_valid_png(files / "plots" / name)
    rows = list(csv.DictReader((files / "depth_views.csv").open()))
    assert [row["view"] for row in rows] == ["00000000", "00000001", "00000002", "scene"]
    # The error cloud back-projects the predictions with the scene's cameras: 1 mm behind the surface.
    error_cloud = read_ply(files / "errors_depth.ply").points
    from aarmvs.evaluation.pointcloud import nearest_distances

    assert np.median(nearest_distances(error_cloud, cloud)) < 3.0
    shutil.rmtree(scene)


def test_point_cloud_options_validate_completes_a_copy():
    from aarmvs.evaluation.options import PointCloudOptions

    given = PointCloudOptions(tanks_scene="Ignatius", bbox=[0, 0, 0, 1, 1, 1])
    checked = given.validate()
    assert checked.tau == 0.003 and checked.tanks.tau == 0.003 and checked.bbox == (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
    assert given.tau is None and given.tanks.tau == 0.01 and given.bbox == [0, 0, 0, 1, 1, 1]
