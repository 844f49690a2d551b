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
TINY = ["--max-size", "64x48", "--num-views", "3", "--num-depths", "8", "--device", "cpu",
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
    assert options.depth.prepare.max_size == (960, 544) and options.depth.prepare.fit == "pad" and options.depth.inverse_depth
    assert options.depth.num_depths == 96 and options.depth.weights == "blended"
    assert options.fusion.confidence_threshold == 0.5
    dtu = options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O", "--preset", "dtu"]))
    assert (dtu.depth.prepare.max_size, dtu.depth.num_views, dtu.depth.num_depths, dtu.depth.interval_scale) == ((800, 600), 7, 512, None)
    assert dtu.fusion.confidence_threshold == 0.3 and dtu.depth.inverse_depth is False
    assert json.dumps(dtu.to_dict())  # the settings are JSON-ready
    # Refined depth and factors that follow the depth resolution unless fixed; fast sets none by hand.
    assert dtu.depth.refine == "parabola" and dtu.fusion.pixel_factor is None and dtu.fusion.depth_factor is None
    fast = options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O", "--preset", "fast"]))
    assert fast.fusion.pixel_factor is None and fast.fusion.depth_factor is None
    authors = options_from_args(build_parser().parse_args(
        ["reconstruct", "S", "-o", "O", "--refine", "none", "--pixel-factor", "0.25", "--depth-factor", "0.00077",
         "--levels", *map(str, range(1, 11))]))
    assert authors.depth.refine == "none" and (authors.fusion.pixel_factor, authors.fusion.depth_factor) == (0.25, 0.00077)
    assert authors.fusion.levels == tuple(range(1, 11))
    plain = options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O", "--num-depths", "48"]))
    assert plain.preset == "auto" and plain.given["depth"] == {"num_depths": 48} and plain.given["fusion"] == {}


def test_auto_picks_dtu_for_dtu_cams_and_general_for_others_and_sizes_for_the_cpu(base_scene: Path) -> None:
    import torch

    from aarmvs.io.scene import read_scene
    from aarmvs.pipeline.run.presets import CPU_LIMITS, resolve_auto

    dtu = SHARED / "data" / "dtu_scan24_mvsnet"
    if not dtu.is_dir():
        pytest.skip("needs ../shared/data/dtu_scan24_mvsnet")
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    name, depth, fusion = resolve_auto(read_scene(dtu), cuda, {}, {})
    assert name == "dtu" and (depth.prepare.max_size, depth.num_views, depth.num_depths) == ((800, 600), 7, 512)
    name, depth, _ = resolve_auto(read_scene(dtu), cpu, {"num_depths": 128}, {"confidence_threshold": 0.5})
    assert name == "dtu" and depth.num_depths == 128  # given: kept on the CPU
    assert (depth.prepare.max_size, depth.num_views) == (CPU_LIMITS["max_size"], CPU_LIMITS["num_views"])
    name, depth, fusion = resolve_auto(read_scene(base_scene), cpu, {"max_size": (64, 48)}, {})
    assert name == "general" and depth.prepare.max_size == (64, 48) and depth.num_depths == CPU_LIMITS["num_depths"]
    assert depth.inverse_depth is None and fusion.confidence_threshold == 0.3
    assert (fusion.depth_factor, fusion.pixel_factor) == (None, None)  # they follow the sweep's resolution


def test_config_file_then_flags(tmp_path: Path) -> None:
    from aarmvs.cli.reconstruct import options_from_args

    toml = tmp_path / "run.toml"
    toml.write_text('preset = "fast"\n[depth]\nnum_depths = 96\nmax_size = [320, 240]\n[fusion]\nconfidence_threshold = 0.2\n')
    args = build_parser().parse_args(["reconstruct", "S", "-o", "O", "--config", str(toml), "--num-depths", "32"])
    options = options_from_args(args)
    assert options.preset == "fast" and options.depth.num_depths == 32 and options.depth.prepare.max_size == (320, 240)
    assert options.fusion.confidence_threshold == 0.2
    saved = tmp_path / "settings.json"
    saved.write_text(json.dumps(options.to_dict()))
    again = options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O", "--config", str(saved)]))
    assert again.depth.fingerprint() == options.depth.fingerprint() and again.fusion == options.fusion
    # A run's settings.json from before the texture test of level 0 repeats that run: the test stays off.
    written = options.to_dict()
    assert "depth_run" in written and written["fusion"].pop("level_zero_contrast") == 1.0
    saved.write_text(json.dumps(written))
    older = options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O", "--config", str(saved)]))
    assert older.fusion.level_zero_contrast == 0.0 and older.fusion.level_zero_confidence == options.fusion.level_zero_confidence
    toml.write_text('[fusion]\nlevel_zero_confidence = 0.6\n')  # a file a person wrote: today's defaults
    assert options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O", "--config", str(toml)])
                             ).fusion.level_zero_contrast == 1.0


def test_bad_config_and_device(capsys, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[depth]\nnum_depth = 3\n")
    assert "num_depth" in _error(capsys, ["reconstruct", str(tmp_path), "-o", str(tmp_path / "o"), "--config", str(bad)])
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    assert "broken.json" in _error(capsys, ["reconstruct", str(tmp_path), "-o", str(tmp_path / "o"),
                                            "--config", str(broken)])
    assert "cuda:N" in _error(capsys, ["depth", str(tmp_path), "-o", str(tmp_path / "o"), "--device", "gpu0"])
    beyond = tmp_path / "beyond.toml"
    beyond.write_text("[depth]\nnum_depths = 1000000\n")
    message = _error(capsys, ["reconstruct", str(tmp_path), "-o", str(tmp_path / "o"), "--config", str(beyond)])
    assert str(beyond) in message and "--num-depths must be at most" in message


def test_device_cuda_n() -> None:
    import torch

    from aarmvs.device import resolve_device
    from aarmvs.errors import AarmvsError
    from aarmvs.pipeline.depth.predict import DepthOptions

    DepthOptions(device="cuda:1").validate()
    if torch.cuda.device_count() > 0:
        assert resolve_device("cuda:0") == torch.device("cuda", 0)
    with pytest.raises(AarmvsError, match="GPU|CUDA"):
        resolve_device(f"cuda:{torch.cuda.device_count()}")


def test_depth_defaults_parse() -> None:
    args = build_parser().parse_args(["depth", "S", "-o", "O", "--ref-views", "0,3-5", "--max-size", "160x120"])
    assert args.ref_views == [0, 3, 4, 5] and args.max_size == (160, 120) and args.resize_convention == "mvsnet"
    assert args.refine == "parabola"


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
