"""A rerun keeps the evaluation report only when nothing the evaluation read changed, and the report is intact."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from aarmvs.io.cams import read_cam, write_cam
from aarmvs.io.scene import read_scene
from aarmvs.pipeline.run.evaluation_record import evaluation_inputs, kept_report, record_report
from aarmvs.synthetic.scene import generate_scene

SETTINGS = {"threshold": (6.25).hex(), "plots": True}


@pytest.fixture(scope="module")
def scene_root(tmp_path_factory) -> Path:
    return generate_scene(tmp_path_factory.mktemp("record") / "scene", views=3, size=(64, 48))


def _evaluated(scene_root: Path, tmp_path: Path) -> tuple[Path, Path, list[Path]]:
    """A copy of the scene, a report folder as an evaluation leaves it (report, one figure) and its record."""
    scene = tmp_path / "scene"
    shutil.copytree(scene_root, scene)
    report_dir = tmp_path / "evaluation"
    (report_dir / "plots").mkdir(parents=True)
    (report_dir / "plots" / "depth_00000000.png").write_bytes(b"figure")
    report = {"files": ["plots/depth_00000000.png", "report.json"],
              "point_cloud": {"metrics": {"precision": 0.9, "recall": 0.8, "fscore": 0.85, "threshold": 6.25,
                                          "voxel_size": 3.125}},
              "depth": {"scene": {"median_abs_error": 2.5, "completeness": 1.0}}}
    (report_dir / "report.json").write_text(json.dumps(report))
    files = [scene / "gt" / "points.ply", *sorted((scene / "gt" / "depth").iterdir()), scene / "images" / "00000000.png"]
    record_report(report_dir, evaluation_inputs(files, read_scene(scene), [0, 1], SETTINGS))
    return scene, report_dir, files


def _inputs(scene: Path, files: list[Path], settings: dict = SETTINGS) -> dict:
    return evaluation_inputs(files, read_scene(scene), [0, 1], settings)


def test_an_unchanged_evaluation_is_kept(scene_root: Path, tmp_path: Path) -> None:
    scene, report_dir, files = _evaluated(scene_root, tmp_path)
    kept = kept_report(report_dir, _inputs(scene, files))
    assert kept is not None and kept["point_cloud"]["metrics"]["precision"] == 0.9


def test_a_changed_file_camera_or_setting_evaluates_again(scene_root: Path, tmp_path: Path) -> None:
    scene, report_dir, files = _evaluated(scene_root, tmp_path)
    assert kept_report(report_dir, _inputs(scene, files, {**SETTINGS, "threshold": (6.5).hex()})) is None
    assert kept_report(report_dir, _inputs(scene, files[:-1])) is None  # another set of files read
    cam = read_cam(scene / "cams" / "00000001_cam.txt")
    moved = cam.extrinsic.copy()
    moved[2, 3] += 1e-3
    write_cam(scene / "cams" / "00000001_cam.txt", moved, cam.intrinsic, cam.depth_min, cam.depth_interval)
    assert kept_report(report_dir, _inputs(scene, files)) is None  # a camera moved
    scene, report_dir, files = _evaluated(scene_root, tmp_path / "again")
    with open(files[0], "ab") as handle:
        handle.write(b"\n")
    assert kept_report(report_dir, _inputs(scene, files)) is None  # the ground truth's bytes changed


@pytest.mark.parametrize("damage", ["no record", "record not JSON", "record a list", "record a symlink",
                                    "report edited", "report not JSON", "figure gone", "precision a string"])
def test_a_missing_altered_or_crafted_record_or_report_evaluates_again(scene_root: Path, tmp_path: Path,
                                                                      damage: str) -> None:
    scene, report_dir, files = _evaluated(scene_root, tmp_path)
    record, report = report_dir / "inputs.json", report_dir / "report.json"
    if damage == "no record":
        record.unlink()
    elif damage == "record not JSON":
        record.write_bytes(b"\xff{")
    elif damage == "record a list":
        record.write_text("[1, 2]")
    elif damage == "record a symlink":  # to an intact copy of itself: refused all the same
        shutil.copy(record, tmp_path / "elsewhere.json")
        record.unlink()
        record.symlink_to(tmp_path / "elsewhere.json")
    elif damage == "report edited":
        report.write_text(report.read_text().replace("0.9", "0.99"))
    elif damage == "report not JSON":
        report.write_text("{")
        _rerecord(report_dir, scene, files)
    elif damage == "figure gone":
        (report_dir / "plots" / "depth_00000000.png").unlink()
    else:  # a report crafted with a record that matches it
        report.write_text(report.read_text().replace("0.9", '"x"'))
        _rerecord(report_dir, scene, files)
    assert kept_report(report_dir, _inputs(scene, files)) is None


def _rerecord(report_dir: Path, scene: Path, files: list[Path]) -> None:
    record_report(report_dir, _inputs(scene, files))


@pytest.mark.weights
def test_a_cropped_runs_kept_evaluation_still_says_its_depth_maps_were_not_evaluated(tmp_path: Path) -> None:
    from aarmvs.cli import main
    from tests.support import SHARED

    weights = SHARED / "weights" / "model_dtu_v2.ckpt"
    if not weights.is_file():
        pytest.skip(f"needs {weights}")
    scene = generate_scene(tmp_path / "scene", views=3, size=(80, 44))  # cropped to fit the network
    notes, created = [], []
    for _ in range(2):
        assert main(["reconstruct", str(scene), "-o", str(tmp_path / "out"), "--preset", "fast", "--num-depths", "8",
                     "--max-size", "64x48", "--device", "cpu", "--workers", "1", "--weights", str(weights),
                     "--no-eval-plots", "--quiet"]) == 0
        summary = json.loads((tmp_path / "out" / "summary.json").read_text())
        notes.append(summary["evaluation"].get("depth_note"))
        created.append(json.loads((tmp_path / "out" / "evaluation" / "report.json").read_text())["created"])
    assert notes[0] is not None and notes[1] == notes[0]  # the second run kept the report: the note stays
    assert created[1] == created[0]
