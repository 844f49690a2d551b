"""PFM: hand-built bytes in both byte orders and channel counts, round trips, bad files."""

import struct

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.pfm import pfm_shape, read_pfm, write_pfm
from tests.support import SHARED


def _hand_built(kind: bytes, width: int, height: int, scale: bytes, rows_bottom_up: list[list[float]], fmt: str):
    body = b"".join(struct.pack(fmt + "f" * len(row), *row) for row in rows_bottom_up)
    return kind + b"\n" + f"{width} {height}".encode() + b"\n" + scale + b"\n" + body


@pytest.mark.parametrize(("scale", "fmt"), [(b"-1.0", "<"), (b"1.0", ">")])
def test_grey_both_byte_orders(tmp_path, scale, fmt):
    # File rows are bottom-up: the first stored row is the bottom image row.
    data = _hand_built(b"Pf", 3, 2, scale, [[4.0, 5.0, 6.0], [1.0, 2.0, 3.0]], fmt)
    (tmp_path / "d.pfm").write_bytes(data)
    depth = read_pfm(tmp_path / "d.pfm")
    assert depth.dtype == np.float32 and depth.shape == (2, 3)
    assert depth.tolist() == [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]


@pytest.mark.parametrize(("scale", "fmt"), [(b"-0.5", "<"), (b"2.0", ">")])
def test_colour_both_byte_orders(tmp_path, scale, fmt):
    bottom, top = [1, 2, 3, 4, 5, 6], [7, 8, 9, 10, 11, 12]
    data = _hand_built(b"PF", 2, 2, scale, [bottom, top], fmt)
    (tmp_path / "c.pfm").write_bytes(data)
    image = read_pfm(tmp_path / "c.pfm")
    assert image.shape == (2, 2, 3)
    assert image[0].ravel().tolist() == top and image[1].ravel().tolist() == bottom


def test_writer_bytes_match_the_format(tmp_path):
    write_pfm(tmp_path / "w.pfm", np.array([[1.0, 2.0], [3.0, 4.0]], dtype=np.float32))
    expected = b"Pf\n2 2\n-1.0\n" + struct.pack("<4f", 3.0, 4.0, 1.0, 2.0)
    assert (tmp_path / "w.pfm").read_bytes() == expected


@pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3)])
def test_round_trip(tmp_path, shape):
    array = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    write_pfm(tmp_path / "r.pfm", array)
    assert np.array_equal(read_pfm(tmp_path / "r.pfm"), array)


def test_real_gt_depth_if_present():
    
    path = SHARED / "data" / "dtu_train_2view" / "depth_map_0000.pfm"
    if not path.exists():
        pytest.skip("shared DTU training depth not available")
    depth = read_pfm(path)
    valid = depth > 0
    assert depth.shape == (128, 160) and valid.sum() == 16565
    assert depth[valid].min() == pytest.approx(492.4, abs=0.1) and depth.max() == pytest.approx(813.9, abs=0.1)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"P6\n2 2\n255\n", "not a PFM file"),
        (b"Pf\n2 2\n-1.0\n" + b"\0" * 12, "truncated PFM data: 12 bytes, expected 16"),
        (b"Pf\n0 2\n-1.0\n", "zero size or scale"),
        (b"Pf\n2 2\n0\n" + b"\0" * 16, "zero size or scale"),
    ],
)
def test_bad_files(tmp_path, data, message):
    (tmp_path / "bad.pfm").write_bytes(data)
    with pytest.raises(AarmvsError) as caught:
        read_pfm(tmp_path / "bad.pfm")
    assert str(tmp_path / "bad.pfm") in str(caught.value) and message in str(caught.value)


def test_shape_from_the_header_alone(tmp_path):
    write_pfm(tmp_path / "d.pfm", np.zeros((7, 11), np.float32))
    assert pfm_shape(tmp_path / "d.pfm") == (7, 11)
    data = (tmp_path / "d.pfm").read_bytes()
    (tmp_path / "t.pfm").write_bytes(data[:-4])
    with pytest.raises(AarmvsError, match="truncated PFM data"):
        pfm_shape(tmp_path / "t.pfm")
    (tmp_path / "n.pfm").write_bytes(b"P6 1 1 255\n\x00\x00\x00")
    with pytest.raises(AarmvsError, match="not a PFM file"):
        pfm_shape(tmp_path / "n.pfm")
