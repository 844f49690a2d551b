"""``aarmvs sfm`` on real DTU photos (downsized): progress, summary, the scene it writes, reuse, masks, errors."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from aarmvs.cli import main
from aarmvs.errors import AarmvsError
from aarmvs.sfm.colmap import (SfmOptions, matching_pairs, observation_errors, photos_to_scene, planned_pairs,
                               sfm_fingerprint)
from tests.support import SHARED

DTU_PHOTOS = SHARED / "data" / "dtu_scan24" / "images"
NAMES = [f"{index:06d}.png" for index in range(10, 15)]
SIZE = (400, 300)


@pytest.fixture(scope="module")
def photos(tmp_path_factory) -> Path:
    """Five DTU scan 24 photos at 400x300 (SfM then takes seconds)."""
    from PIL import Image

    if not DTU_PHOTOS.is_dir():
        pytest.skip("needs ../shared/data/dtu_scan24")
    pytest.importorskip("pycolmap")
    folder = tmp_path_factory.mktemp("photos")
    for name in NAMES:
        Image.open(DTU_PHOTOS / name).resize(SIZE, Image.BILINEAR).save(folder / name)
    return folder


def _copy(photos: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "photos"
    shutil.copytree(photos, copy)
    return copy


def test_matching_pairs_of_each_matcher() -> None:
    names = ["a", "b", "c", "d"]
    exhaustive = matching_pairs(names, SfmOptions())
    assert len(exhaustive) == 6 and ("a", "d") in exhaustive
    assert matching_pairs(names, SfmOptions(matcher="sequential", sequential_overlap=1, quadratic_overlap=False)) == [
        ("a", "b"), ("b", "c"), ("c", "d")]
    assert len(matching_pairs(names, SfmOptions(matcher="sequential", sequential_overlap=2, quadratic_overlap=False))) == 5
    many = [f"{i:03d}" for i in range(40)]
    quadratic = matching_pairs(many, SfmOptions(matcher="sequential", sequential_overlap=3))
    assert ("000", "004") in quadratic and ("000", "032") in quadratic and ("000", "005") not in quadratic
    assert len(quadratic) == len(set(quadratic)) == 37 + 38 + 39 + 36 + 32 + 24 + 8  # steps 1, 2, 3, 4, 8, 16, 32
    with pytest.raises(ValueError, match="retrieval_pairs"):
        matching_pairs(names, SfmOptions(matcher="retrieval"))


def test_auto_options_are_sized_to_the_depth_stage_and_the_photo_count(tmp_path: Path) -> None:
    cpu = SfmOptions().sized_for(photos=49, photo_side=1600, depth_side=320)  # the CPU default depth input
    assert (cpu.max_image_size, cpu.max_features, cpu.matcher) == (1000, 2048, "retrieval")
    assert SfmOptions().sized_for(photos=20, photo_side=1600, depth_side=320).matcher == "exhaustive"
    gpu = SfmOptions().sized_for(photos=49, photo_side=1600, depth_side=800)
    assert (gpu.max_image_size, gpu.max_features) == (1600, 4096)  # never above the photos' size
    small = SfmOptions().sized_for(photos=5, photo_side=400, depth_side=None)
    assert (small.max_image_size, small.max_features) == (400, 2048)
    assert SfmOptions().sized_for(photos=21, photo_side=1600, depth_side=320).matcher == "retrieval"
    tree = tmp_path / "tree.bin"
    tree.write_bytes(b"")
    assert SfmOptions(vocab_tree=tree).sized_for(photos=61, photo_side=1600, depth_side=320).matcher == "vocabtree"
    given = SfmOptions(max_image_size=1200, max_features=4096, matcher="exhaustive").sized_for(500, 1600, 320)
    assert (given.max_image_size, given.max_features, given.matcher) == (1200, 4096, "exhaustive")


def test_plan_line_estimates_each_stage_and_suggests_a_matcher_when_exhaustive_is_long() -> None:
    from aarmvs.sfm.plan import sfm_plan

    options = SfmOptions(matcher="exhaustive").sized_for(photos=49, photo_side=1600, depth_side=320)
    plan = sfm_plan(49, (1600, 1200), 1176, options)
    line = plan.describe()
    assert line.startswith("SfM plan: 49 photos at 1000x750 (from 1600x1200), up to 2048 features each, "
                           "exhaustive matching of 1176 pairs, ")
    names = [f"{i:06d}.png" for i in range(49)]
    retrieval = SfmOptions().sized_for(photos=49, photo_side=1600, depth_side=320)
    assert planned_pairs(names, retrieval) == 490 and planned_pairs(names[:5], retrieval) == 10
    assert "retrieval matching of up to 490 pairs" in sfm_plan(49, (1600, 1200), 490, retrieval).describe()
    stages = plan.stage_seconds()
    assert set(stages) == {"features", "matching", "mapping", "scene"} and all(s > 0 for s in stages.values())
    assert "about" in line and "\n" not in line
    big = SfmOptions(max_image_size=1600, max_features=8192, matcher="exhaustive")
    long = sfm_plan(300, (1600, 1200), 300 * 299 // 2, big)
    assert long.stage_seconds()["matching"] > 600 and "--matcher retrieval" in long.describe().splitlines()[1]
    fewer = SfmOptions(max_image_size=1600, max_features=2048, matcher="exhaustive")
    ratio = long.stage_seconds()["matching"] / sfm_plan(300, (1600, 1200), 44850, fewer).stage_seconds()["matching"]
    assert 4 < ratio < 16  # 4x the features: more than 4x the time, less than the brute force's 16x


def test_options_validate(tmp_path: Path) -> None:
    for bad in (dict(camera_model="PINHOLE_X"), dict(matcher="vocabtree"), dict(max_image_size=10), dict(max_features=-1),
                dict(vocab_tree=tmp_path / "no-tree.bin"),
                dict(gpu="tpu"), dict(masks=tmp_path / "none"), dict(sequential_overlap=0),
                dict(retrieval_partners=0), dict(retrieval_features=1), dict(matcher="nearest"),
                dict(max_reprojection_error=0), dict(max_reprojection_error=float("nan"))):
        with pytest.raises(AarmvsError):
            SfmOptions(**bad).validate()


def test_fingerprint_follows_photos_and_options(tmp_path: Path) -> None:
    (tmp_path / "a.png").write_bytes(b"1")
    photos = [tmp_path / "a.png"]
    first = sfm_fingerprint(photos, SfmOptions())
    assert sfm_fingerprint(photos, SfmOptions()) == first
    assert sfm_fingerprint(photos, SfmOptions(max_features=1024)) != first
    os.utime(photos[0], ns=(1, 1))
    assert sfm_fingerprint(photos, SfmOptions()) != first


@pytest.mark.slow
def test_sfm_command_writes_the_scene_and_reuses_it(capsys, photos: Path, tmp_path: Path) -> None:
    """Also: the mapper drops observations beyond --sfm-max-reprojection-error (at COLMAP's 4 px, these
    photos keep observations up to 3.4 px off; undistortion moves them by a few hundredths of a pixel)."""
    from aarmvs.io.scene import read_scene

    scene_dir = tmp_path / "scene"
    flags = ["--matcher", "sequential", "--sequential-overlap", "4", "--sfm-max-reprojection-error", "1"]
    assert main(["sfm", str(photos), "-o", str(scene_dir), *flags]) == 0
    captured = capsys.readouterr()
    assert "SfM features" in captured.err and "SfM matching" in captured.err and "/10 [" in captured.err  # 10 pairs
    summary = captured.out.splitlines()[0]
    assert summary.startswith("structure from motion: 5/5 photos registered") and "reprojection error" in summary
    assert sorted(p.name for p in scene_dir.iterdir()) == ["cams", "images", "pair.txt", "sfm.json", "sparse"]
    scene = read_scene(scene_dir)
    assert len(scene.views) == 5 and all(scene.pairs[v] for v in scene.view_ids)
    record = json.loads((scene_dir / "sfm.json").read_text())
    assert [row[1] for row in record["views"]] == NAMES
    for view_id, _, near, far in record["views"]:
        assert scene.views[view_id].depth_min == pytest.approx(near) and scene.views[view_id].depth_max == pytest.approx(far)
    assert record["summary"]["mean_track_length"] > 2 and record["summary"]["reprojection_error"] < 2
    assert record["fingerprint"]["options"]["max_reprojection_error"] == 1
    import pycolmap

    errors = observation_errors(pycolmap.Reconstruction(scene_dir / "sparse"))
    assert errors.max() <= 1.05 and 0.5 < errors.mean() / record["summary"]["reprojection_error"] < 1.5

    stamp = (scene_dir / "cams" / "00000000_cam.txt").stat().st_mtime_ns
    start = time.perf_counter()
    assert main(["sfm", str(photos), "-o", str(scene_dir), *flags]) == 0
    assert time.perf_counter() - start < 5
    assert "reused a finished SfM: 5/5" in capsys.readouterr().out
    assert (scene_dir / "cams" / "00000000_cam.txt").stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_retrieval_matcher_registers_every_photo_with_fewer_pairs(capsys, photos: Path, tmp_path: Path) -> None:
    """The retrieval pass picks each photo's 2 best partners among 5 photos handed over in shuffled names
    (no order to lean on): 5 to 8 of the 10 pairs are matched and every photo is registered."""
    shuffled = tmp_path / "shuffled"
    shuffled.mkdir()
    for index, name in enumerate(NAMES):  # photo k gets a name whose order has nothing to do with k
        shutil.copy(photos / name, shuffled / f"{(index * 3) % 5}_{name}")
    assert main(["sfm", str(shuffled), "-o", str(tmp_path / "scene"), "--matcher", "retrieval",
                 "--retrieval-partners", "2"]) == 0
    captured = capsys.readouterr()
    line = next(line for line in captured.err.splitlines() if line.startswith("SfM retrieval: "))
    chosen = int(line.split()[2])
    assert 5 <= chosen <= 8 and "of 10 pairs to match (2 partners per photo" in line, line
    assert captured.out.startswith("structure from motion: 5/5 photos registered")


@pytest.mark.slow
def test_masks_keep_features_out_and_are_undistorted_into_the_scene(photos: Path, tmp_path: Path) -> None:
    from aarmvs.io.images import read_image, write_image

    masks = tmp_path / "masks"
    band = np.full(SIZE[::-1], 255, dtype=np.uint8)
    band[: SIZE[1] // 4] = 0  # no features in the top quarter
    for name in NAMES:  # named the COLMAP way (NAME.png)
        write_image(masks / f"{name}.png", band)
    write_image(masks / f"{NAMES[2]}.png", np.zeros(SIZE[::-1], dtype=np.uint8))  # no features at all here
    summary = photos_to_scene(photos, tmp_path / "scene", SfmOptions(masks=masks), show_progress=False)
    assert NAMES[2] in summary.unregistered and summary.registered >= 2
    assert f"not registered (left out): {', '.join(summary.unregistered)}" in summary.describe()
    written = sorted((tmp_path / "scene" / "masks").iterdir())
    assert len(written) == summary.registered
    kept = np.asarray(read_image(written[0]))[..., 0] > 0
    # Undistortion with the camera that SfM estimates moves the band's edge by a few pixels (seen: 1 to 6),
    # more near the corners: the edge stays near a quarter of the height, masked above, kept below.
    rows, height = kept.mean(axis=1), kept.shape[0]
    edge = int(np.argmax(rows > 0.5))
    assert abs(edge - height / 4) <= 0.05 * height, edge
    assert rows[: round(0.15 * height)].max() == 0 and rows[round(0.35 * height) :].min() > 0.9


@pytest.mark.slow
def test_too_few_photos_and_too_few_registered(photos: Path, tmp_path: Path) -> None:
    from aarmvs.io.images import write_image

    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(photos / NAMES[0], one / NAMES[0])
    with pytest.raises(AarmvsError, match="at least two photos"):
        photos_to_scene(one, tmp_path / "s1", show_progress=False)
    with pytest.raises(AarmvsError, match="photo folder does not exist"):
        photos_to_scene(tmp_path / "none", tmp_path / "s1", show_progress=False)
    with pytest.raises(AarmvsError, match="not a scene written by aarmvs sfm"):
        photos_to_scene(photos, one, show_progress=False)  # a folder with other files is never replaced
    assert (one / NAMES[0]).is_file()
    blank = tmp_path / "blank"
    blank.mkdir()
    for name in NAMES[:3]:
        write_image(blank / name, np.full((SIZE[1], SIZE[0], 3), 128, dtype=np.uint8))
    with pytest.raises(AarmvsError, match="registered"):
        photos_to_scene(blank, tmp_path / "s2", show_progress=False)
    assert not (tmp_path / "s2").exists()  # nothing half-written


@pytest.mark.slow
@pytest.mark.weights
def test_reconstruct_photos_reuses_a_finished_sfm(capsys, photos: Path, tmp_path: Path) -> None:
    weights = SHARED / "weights" / "model_dtu_v2.ckpt"
    if not weights.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    out = tmp_path / "out"
    tiny = ["--weights", str(weights), "--max-size", "64x48", "--num-views", "3", "--device", "cpu", "--quiet"]
    assert main(["reconstruct", str(photos), "-o", str(out), "--num-depths", "8", *tiny]) == 0
    first = json.loads((out / "summary.json").read_text())
    stamp = (out / "sfm_scene" / "sfm.json").stat().st_mtime_ns
    assert main(["reconstruct", str(photos), "-o", str(out), "--num-depths", "12", *tiny]) == 0
    second = json.loads((out / "summary.json").read_text())
    assert second["computed"] == 5 and second["seconds"]["sfm"] < 15 and first["seconds"]["sfm"] > second["seconds"]["sfm"]
    assert (out / "sfm_scene" / "sfm.json").stat().st_mtime_ns == stamp
    assert "reused a finished SfM: 5/5" in (out / "log.txt").read_text()
    copy = _copy(photos, tmp_path)
    os.utime(copy / NAMES[0], ns=(1, 1))  # a changed photo: SfM runs again (one view's depth suffices here)
    assert main(["reconstruct", str(copy), "-o", str(out), "--num-depths", "12", "--ref-views", "0", *tiny]) == 0
    assert (out / "sfm_scene" / "sfm.json").stat().st_mtime_ns != stamp


def test_verbose_shows_colmaps_own_log() -> None:
    pycolmap = pytest.importorskip("pycolmap")
    from aarmvs.sfm.colmap import require_pycolmap

    try:
        require_pycolmap(verbose=True)
        assert pycolmap.logging.minloglevel == 0
        require_pycolmap()
        assert pycolmap.logging.minloglevel == 1  # warnings and errors only
    finally:
        pycolmap.logging.minloglevel = 1


@pytest.mark.slow
def test_a_file_that_is_no_vocabulary_tree_ends_in_one_line_and_leaves_nothing(photos, tmp_path: Path, capfd) -> None:
    """COLMAP aborts its process (SIGABRT, a C++ stack) on a foreign vocabulary tree: the matching runs in a
    child process, whose death becomes one line naming the file; no staging folder is left. The command
    runs in this process (the crashing process is the command's own child); the child's output would reach
    this process's file descriptors, which ``capfd`` checks are left empty."""
    from tests.support import one_error_line, run_aarmvs_here

    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not a vocabulary tree\n")
    out = tmp_path / "work" / "scene"
    out.parent.mkdir()
    result = run_aarmvs_here("sfm", str(photos), "-o", str(out), "--matcher", "vocabtree", "--vocab-tree", str(junk), "--quiet")
    line = one_error_line(result)
    assert capfd.readouterr() == ("", ""), "the child's output reached the terminal"
    assert str(junk) in line and "vocabulary-tree matching crashed (SIGABRT" in line, line
    assert list(out.parent.iterdir()) == [] and sorted(p.name for p in photos.iterdir()) == NAMES
