"""``aarmvs import`` end to end: the real DTU scan 24 (IDR layout) and broken inputs."""


import numpy as np
import pytest

from aarmvs.cli import main
from aarmvs.io.cams import read_cam
from aarmvs.io.pairs import read_pairs
from aarmvs.io.scene import read_scene
from tests.support import SHARED

DATA = SHARED / "data"


def _linked_copy(src, copy, skip: str = ""):
    """A folder of links to ``src``'s files (but ``skip``), so a regression cannot write into the shared data."""
    copy.mkdir()
    for path in src.iterdir():
        if path.name != skip:
            (copy / path.name).symlink_to(path)
    return copy


@pytest.mark.slow
def test_idr_import_reproduces_the_mvsnet_dtu_scene(tmp_path, capsys):
    src, reference = DATA / "dtu_scan24", DATA / "dtu_scan24_mvsnet"
    pair_list = DATA / "dtu_pairs" / "configs" / "dtu_pairs.txt"
    if not (src.exists() and reference.exists() and pair_list.exists()):
        pytest.skip("shared DTU scan24 data not available")
    out = tmp_path / "scan24"
    code = main(["import", str(src), "-o", str(out), "--pairs", str(pair_list),
                 "--depth-min", "425", "--depth-interval", "2.5"])  # fmt: skip
    assert code == 0 and "imported 49 views" in capsys.readouterr().out
    for k in range(49):
        ours = read_cam(out / "cams" / f"{k:08d}_cam.txt")
        theirs = read_cam(reference / "cams" / f"{k:08d}_cam.txt")
        for a, b in ((ours.intrinsic, theirs.intrinsic), (ours.extrinsic, theirs.extrinsic)):
            assert np.allclose(a, b, rtol=1e-4, atol=1e-4 * np.abs(b).max()), f"view {k}"
        assert (ours.depth_min, ours.depth_interval, ours.num_depth) == (425.0, 2.5, None)
    assert read_pairs(out / "pair.txt") == read_pairs(reference / "pair.txt")
    scene = read_scene(out)
    assert scene.views[48].camera.size == (1600, 1200)
    assert (out / "images" / "00000007.png").read_bytes() == (src / "images" / "000007.png").read_bytes()
    assert (out / "import.json").exists()


def test_middlebury_import_via_cli(tmp_path, capsys):
    src = DATA / "middlebury_dinoSR"
    if not src.exists():
        pytest.skip("shared Middlebury dinoSR data not available")
    assert main(["import", str(src), "-o", str(tmp_path / "dino"), "--num-depth", "128"]) == 0
    scene = read_scene(tmp_path / "dino")
    assert len(scene.views) == 16 and all(v.num_depth == 128 for v in scene.views.values())
    # README box depth range 0.5873-0.7186 (SOURCE.md), widened by 5 %.
    assert min(v.depth_min for v in scene.views.values()) == pytest.approx(0.5873 * 0.95, abs=2e-4)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--format", "auto"], "unknown scene format"),
        (["--format", "colmap"], "no COLMAP model"),
        (["--format", "idr"], "no IDR camera file"),
        (["--depth-min", "3"], "give --depth-min with exactly one of --depth-interval or --depth-max"),
    ],
)
def test_broken_input_exits_2_with_one_line(tmp_path, capsys, args, message):
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "readme.txt").write_text("not a scene")
    code = main(["import", str(tmp_path / "src"), "-o", str(tmp_path / "out"), *args])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("aarmvs import: error:") and message in lines[0]
    assert not (tmp_path / "out").exists()


def test_missing_depth_range_message(tmp_path, capsys):
    src = DATA / "middlebury_templeSR"
    if not src.exists():
        pytest.skip("shared Middlebury templeSR data not available")
    copy = _linked_copy(src, tmp_path / "temple", skip="README.txt")
    assert main(["import", str(copy), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"no depth range known for {copy}" in err and "pass --depth-min and --depth-max" in err


def test_output_must_differ_from_source(tmp_path, capsys):
    src = DATA / "middlebury_templeSR"
    if not src.exists():
        pytest.skip("shared Middlebury templeSR data not available")
    copy = _linked_copy(src, tmp_path / "temple")
    assert main(["import", str(copy / "templeSR_par.txt"), "-o", str(copy)]) == 2
    assert f"{copy}: is an input of this command" in capsys.readouterr().err
    assert not (copy / "cams").exists()


def test_import_over_a_scene_needs_overwrite_and_replaces_it_whole(tmp_path, capsys):
    from aarmvs.synthetic.scene import generate_scene

    src = DATA / "middlebury_dinoSR"
    if not src.exists():
        pytest.skip("shared Middlebury dinoSR data not available")
    out = generate_scene(tmp_path / "scene", views=3, size=(64, 48), seed=1)  # a scene with its own gt/
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    assert main(["import", str(src), "-o", str(out)]) == 2
    assert "holds a finished scene output; pass --overwrite" in capsys.readouterr().err
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before
    assert main(["import", str(src), "-o", str(out), "--overwrite"]) == 0
    assert not (out / "gt").exists() and len(read_scene(out).views) == 16  # nothing of the old scene is left


def test_a_bad_camera_line_names_the_input_and_writes_nothing(tmp_path, capsys):
    src = DATA / "middlebury_dinoSR"
    if not src.exists():
        pytest.skip("shared Middlebury dinoSR data not available")
    copy = _linked_copy(src, tmp_path / "dino")
    par = next(copy.glob("*_par.txt"))
    lines = par.read_text().splitlines()
    fields = lines[4].split()
    lines[4] = " ".join([fields[0], "nan", *fields[2:]])
    par.unlink()
    par.write_text("\n".join(lines) + "\n")
    assert main(["import", str(copy), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"{par}: line 5: image line 4 ({fields[0]}) has a non-finite number")
    assert not (tmp_path / "out").exists()
