"""The depth and reconstruct commands: options, presets, and one clear error line for each bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from aarmvs.cli import build_parser, main
from tests.support import SHARED

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
TINY = ["--max-size", "64x48", "--num-views", "3", "--num-depths", "8", "--interval-scale", "20", "--device", "cpu",
        "--quiet"]


@pytest.fixture(scope="module")
def base_scene(tmp_path_factory) -> Path:
    from aarmvs.synthetic.scene import generate_scene

    return generate_scene(tmp_path_factory.mktemp("cli") / "scene", views=3, size=(64, 48), seed=5)


@pytest.fixture
def scene(base_scene: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "scene"
    shutil.copytree(base_scene, copy)
    return copy


def _error(capsys, argv: list[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "error:" in err
    return err


def test_preset_values_and_overrides() -> None:
    from aarmvs.cli.reconstruct import options_from_args

    args = build_parser().parse_args(["reconstruct", "S", "-o", "O", "--preset", "tanks", "--tanks-size", "960",
                                      "--num-depths", "96", "--confidence", "0.5"])
    options = options_from_args(args)
    assert options.depth.max_size == (960, 544) and options.depth.fit == "pad" and options.depth.inverse_depth
    assert options.depth.num_depths == 96 and options.depth.weights == "blended"
    assert options.fusion.confidence_threshold == 0.5
    dtu = options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O"]))
    assert (dtu.depth.max_size, dtu.depth.num_views, dtu.depth.num_depths, dtu.depth.interval_scale) == ((800, 600), 7, 512, 0.4)
    assert dtu.fusion.confidence_threshold == 0.3 and not dtu.depth.inverse_depth
    assert json.dumps(dtu.to_dict())  # the settings are JSON-ready


def test_depth_defaults_parse() -> None:
    args = build_parser().parse_args(["depth", "S", "-o", "O", "--ref-views", "0,3-5", "--max-size", "160x120"])
    assert args.ref_views == [0, 3, 4, 5] and args.max_size == (160, 120) and args.resize_convention == "mvsnet"


def test_missing_scene_folder(capsys, tmp_path: Path) -> None:
    assert "does not exist" in _error(capsys, ["depth", str(tmp_path / "nope"), "-o", str(tmp_path / "o")])


def test_missing_cam_file(capsys, scene: Path, tmp_path: Path) -> None:
    (scene / "cams" / "00000001_cam.txt").unlink()
    err = _error(capsys, ["depth", str(scene), "-o", str(tmp_path / "o"), *TINY])
    assert err.endswith(f"{scene}: view 1 has an image (images/00000001.png) but no cams/00000001_cam.txt")


def test_missing_image(capsys, scene: Path, tmp_path: Path) -> None:
    (scene / "images" / "00000002.png").unlink()
    err = _error(capsys, ["reconstruct", str(scene), "-o", str(tmp_path / "o"), *TINY])
    assert err.endswith(f"{scene}: view 2 has a cam file (00000002_cam.txt) but no image in images/")


def test_pair_file_naming_a_missing_view(capsys, scene: Path, tmp_path: Path) -> None:
    text = (scene / "pair.txt").read_text().splitlines()
    text[2] = "2 7 100.0 1 50.0"
    (scene / "pair.txt").write_text("\n".join(text) + "\n")
    err = _error(capsys, ["depth", str(scene), "-o", str(tmp_path / "o"), *TINY])
    assert err.endswith(f"{scene / 'pair.txt'}: line 3 names view 7, which has no image in images/")


def test_non_positive_depth_range(capsys, scene: Path, tmp_path: Path) -> None:
    cam = scene / "cams" / "00000000_cam.txt"
    lines = cam.read_text().splitlines()
    index = next(i for i, line in enumerate(lines) if line.startswith("425"))
    lines[index] = "-5.0 2.5"
    cam.write_text("\n".join(lines) + "\n")
    err = _error(capsys, ["depth", str(scene), "-o", str(tmp_path / "o"), *TINY])
    assert err.endswith(f"{cam}: depth range must be finite and positive, got -5 2.5")


def test_unreadable_image(capsys, scene: Path, tmp_path: Path) -> None:
    (scene / "images" / "00000001.png").write_bytes(b"not an image")
    assert "00000001.png" in _error(capsys, ["depth", str(scene), "-o", str(tmp_path / "o"), *TINY])


def test_images_of_different_sizes(capsys, scene: Path, tmp_path: Path) -> None:
    from aarmvs.io.images import read_image, write_image

    image = read_image(scene / "images" / "00000001.png")
    write_image(scene / "images" / "00000001.png", np.ascontiguousarray(image[:40, :56]))
    err = _error(capsys, ["depth", str(scene), "-o", str(tmp_path / "o"), *TINY])
    assert err.endswith(f"{scene}: the views of reference 0 have images of different sizes "
                        "(view 0: 64x48, view 1: 56x40, view 2: 64x48); resize them to one size")


def test_fewer_than_two_views(capsys, scene: Path, tmp_path: Path) -> None:
    for view_id in (1, 2):
        (scene / "images" / f"{view_id:08d}.png").unlink()
        (scene / "cams" / f"{view_id:08d}_cam.txt").unlink()
    (scene / "pair.txt").write_text("1\n0\n0\n")
    err = _error(capsys, ["depth", str(scene), "-o", str(tmp_path / "o"), *TINY])
    assert err.endswith(f"{scene}: multi-view stereo needs at least two views, the scene has 1")


def test_photos_without_pycolmap(capsys, monkeypatch, base_scene: Path, tmp_path: Path) -> None:
    import sys

    photos = tmp_path / "photos"
    photos.mkdir()
    for image in (base_scene / "images").iterdir():
        shutil.copy(image, photos / image.name)
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # as if the extra were not installed
    assert "pip install aarmvs[colmap]" in _error(capsys, ["reconstruct", str(photos), "-o", str(tmp_path / "o")])


@pytest.mark.weights
def test_empty_result_after_filtering_writes_no_cloud(capsys, scene: Path, tmp_path: Path) -> None:
    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    out = tmp_path / "o"
    err = _error(capsys, ["reconstruct", str(scene), "-o", str(out), "--weights", str(WEIGHTS), *TINY,
                          "--confidence", "1.0"])
    assert "no points survived" in err and "--confidence" in err
    assert not (out / "fused.ply").exists() and len(list((out / "depth").glob("*.pfm"))) == 3
    assert not list(out.rglob(".*.tmp*"))  # no temporary files left behind


@pytest.mark.weights
def test_depth_command_writes_maps_and_previews(capsys, scene: Path, tmp_path: Path) -> None:
    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    out = tmp_path / "o"
    assert main(["depth", str(scene), "-o", str(out), "--weights", str(WEIGHTS), *TINY, "--ref-views", "0,2"]) == 0
    assert "2 computed" in capsys.readouterr().out
    for folder, suffix in (("depth", "pfm"), ("confidence", "pfm"), ("depth_png", "png"), ("confidence_png", "png")):
        assert sorted(p.name for p in (out / folder).iterdir()) == [f"00000000.{suffix}", f"00000002.{suffix}"]
    assert main(["depth", str(scene), "-o", str(out), "--weights", str(WEIGHTS), *TINY, "--ref-views", "0,2"]) == 0
    printed = capsys.readouterr().out
    assert "0 computed" in printed and "2 already finished" in printed
