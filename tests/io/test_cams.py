"""MVSNet cam files: round trips, the real files, tolerated layouts and malformed input."""


import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.cams import read_cam, write_cam
from tests.support import SHARED


EXTRINSIC = np.array([
    [0.970262684867062, 0.007479911257345454, 0.24193878002945846, -191.01960056536882],
    [-0.014742870492085591, 0.9994929147156284, 0.02822341586184937, 3.2883031084086447],
    [-0.24160498778836104, -0.03095099935122509, 0.9698809543005504, 22.54012005978368],
    [0.0, 0.0, 0.0, 1.0],
])  # fmt: skip
INTRINSIC = np.array([[2892.33, 0.0, 823.205], [0.0, 2883.18, 619.071], [0.0, 0.0, 1.0]])


def test_round_trip_two_numbers_is_exact(tmp_path):
    path = tmp_path / "00000000_cam.txt"
    write_cam(path, EXTRINSIC, INTRINSIC, 425.0, 2.5)
    cam = read_cam(path)
    assert np.array_equal(cam.extrinsic, EXTRINSIC) and np.array_equal(cam.intrinsic, INTRINSIC)
    assert (cam.depth_min, cam.depth_interval, cam.num_depth, cam.depth_max) == (425.0, 2.5, None, None)
    assert path.read_text().splitlines()[-1] == "425.0 2.5"


def test_round_trip_four_numbers_tanks_style(tmp_path):
    path = tmp_path / "cam.txt"
    write_cam(path, EXTRINSIC, INTRINSIC, 0.5123, 0.00271, 256, 1.2031)
    cam = read_cam(path)
    assert (cam.depth_min, cam.depth_interval, cam.num_depth, cam.depth_max) == (0.5123, 0.00271, 256, 1.2031)
    assert path.read_text().splitlines()[-1] == "0.5123 0.00271 256 1.2031"


def test_three_numbers_gives_num_depth_only(tmp_path):
    path = tmp_path / "cam.txt"
    write_cam(path, EXTRINSIC, INTRINSIC, 425.0, 2.5, 192)
    cam = read_cam(path)
    assert cam.num_depth == 192 and cam.depth_max is None


def test_reads_real_dtu_file():
    path = SHARED / "data" / "dtu_scan24_mvsnet" / "cams" / "00000000_cam.txt"
    if not path.exists():
        pytest.skip("shared DTU scan24 MVSNet data not available")
    cam = read_cam(path)
    assert cam.extrinsic[0, 3] == pytest.approx(-191.01961)
    assert cam.intrinsic[0, 0] == pytest.approx(2892.3305)
    assert (cam.depth_min, cam.depth_interval) == (425.0, 2.5)


def test_tolerates_extra_whitespace_and_blank_lines(tmp_path):
    text = (
        "\n\n  extrinsic  \n1 0 0 0\n0 1 0 0\n\n0 0 1 5\n 0   0 0 1\n\n\n\nintrinsic\n"
        "100 0 50\t\n0 100 40\n0 0 1\n\n\n  10  0.5   \n\n"
    )
    path = tmp_path / "cam.txt"
    path.write_text(text)
    cam = read_cam(path)
    assert cam.extrinsic[2, 3] == 5 and cam.intrinsic[1, 2] == 40 and cam.depth_interval == 0.5


def test_depth_line_without_blank_separator(tmp_path):
    path = tmp_path / "cam.txt"
    path.write_text("extrinsic\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\nintrinsic\n1 0 0\n0 1 0\n0 0 1\n2 1\n")
    assert read_cam(path).depth_min == 2


GOOD = "extrinsic\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n\nintrinsic\n10 0 5\n0 10 4\n0 0 1\n\n425 2.5\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "expected 'extrinsic' header"),
        (GOOD.replace("extrinsic", "extrinsics"), "expected 'extrinsic' header"),
        (GOOD.replace("intrinsic\n", "intrinsik\n"), "expected 'intrinsic' header"),
        (GOOD.replace("10 0 5\n", "10 0\n"), "intrinsic has 8 numbers, expected 9"),
        (GOOD.replace("0 1 0 0\n", "0 1 0\n"), "extrinsic has 15 numbers, expected 16"),
        (GOOD.replace("0 0 1 0\n", "0 0 1 x\n"), "'x' is not a number"),
        (GOOD.replace("425 2.5", "425 -2.5"), "depth range must be finite and positive"),
        (GOOD.replace("425 2.5", "nan 2.5"), "depth range must be finite and positive"),
        (GOOD.replace("425 2.5", "425 2.5 192 300"), "must exceed depth_min"),
        (GOOD.replace("425 2.5", "425 2.5 19.5"), "num_depth must be a positive integer"),
        (GOOD.replace("425 2.5", "425"), "depth line has 1 numbers"),
        (GOOD.replace("\n\n425 2.5\n", "\n"), "missing depth line"),
        (GOOD.replace("0 1 0 0\n", "0 2 0 0\n"), "not a rotation matrix"),
        (GOOD.replace("0 0 0 1\n", "0 0 1 1\n"), "extrinsic last row"),
        (GOOD.replace("10 0 5\n", "-10 0 5\n"), "focal lengths must be positive"),
        (GOOD + "\n1 2\n", "unexpected extra lines"),
    ],
)
def test_malformed_files_name_the_file_and_problem(tmp_path, text, message):
    path = tmp_path / "00000007_cam.txt"
    path.write_text(text)
    with pytest.raises(AarmvsError) as caught:
        read_cam(path)
    assert str(path) in str(caught.value)
    assert message in str(caught.value)


def test_missing_file(tmp_path):
    with pytest.raises(AarmvsError, match="cannot read cam file"):
        read_cam(tmp_path / "nope_cam.txt")


def test_writer_refuses_depth_max_without_num_depth(tmp_path):
    with pytest.raises(ValueError):
        write_cam(tmp_path / "cam.txt", EXTRINSIC, INTRINSIC, 1.0, 0.1, depth_max=2.0)
    assert not (tmp_path / "cam.txt").exists()
