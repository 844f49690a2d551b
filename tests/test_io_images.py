"""Images: PNG 8/16-bit, JPEG, grey/RGBA/palette conversion, header-only size, bad files."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from aarmvs.errors import AarmvsError
from aarmvs.io.images import image_size, read_image, write_image

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def _gradient(h=48, w=64):
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u * 4 % 256, v * 5 % 256, (u + v) % 256], axis=-1).astype(np.uint8)


def test_png_8bit_round_trip(tmp_path):
    image = _gradient()
    write_image(tmp_path / "a.png", image)
    back = read_image(tmp_path / "a.png")
    assert back.dtype == np.uint8 and np.array_equal(back, image)


def test_png_16bit_grey_round_trip(tmp_path):
    grey = (np.arange(48 * 64).reshape(48, 64) * 21).astype(np.uint16)
    write_image(tmp_path / "g16.png", grey)
    back = read_image(tmp_path / "g16.png")
    assert back.dtype == np.uint16 and back.shape == (48, 64, 3)
    assert all(np.array_equal(back[..., c], grey) for c in range(3))


def test_jpeg_within_tolerance(tmp_path):
    image = _gradient()
    write_image(tmp_path / "a.jpg", image)
    back = read_image(tmp_path / "a.jpg")
    assert back.shape == image.shape and back.dtype == np.uint8
    assert np.abs(back.astype(int) - image).mean() < 3.0


def test_grey_rgba_and_palette_become_rgb(tmp_path):
    grey = _gradient()[..., 0]
    Image.fromarray(grey).save(tmp_path / "grey.png")
    assert np.array_equal(read_image(tmp_path / "grey.png"), np.repeat(grey[..., None], 3, axis=2))
    rgba = np.concatenate([_gradient(), np.full((48, 64, 1), 7, np.uint8)], axis=2)
    Image.fromarray(rgba).save(tmp_path / "rgba.png")
    assert np.array_equal(read_image(tmp_path / "rgba.png"), rgba[..., :3])
    Image.fromarray(_gradient()).convert("P").save(tmp_path / "p.png")
    assert read_image(tmp_path / "p.png").shape == (48, 64, 3)


def test_sixteen_bit_colour_png_is_refused_not_truncated(tmp_path):
    import struct
    import zlib

    rows = np.full((2, 2, 3), 1000, dtype=">u2")
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 2, 2, 16, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
    (tmp_path / "c16.png").write_bytes(png)
    with pytest.raises(AarmvsError, match="16-bit colour PNG is not supported"):
        read_image(tmp_path / "c16.png")


def test_image_size_reads_the_header_only(tmp_path):
    write_image(tmp_path / "a.png", _gradient(30, 70))
    data = (tmp_path / "a.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[:50])  # header intact, pixel data cut off
    assert image_size(tmp_path / "cut.png") == (70, 30)
    with pytest.raises(AarmvsError, match="cannot read image"):
        read_image(tmp_path / "cut.png")


def test_real_jpeg_size_and_pixels():
    path = SHARED / "data" / "dtu_scan24_mvsnet" / "images" / "00000000.jpg"
    if not path.exists():
        pytest.skip("shared DTU scan24 MVSNet images not available")
    assert image_size(path) == (1600, 1200)
    image = read_image(path)
    assert image.shape == (1200, 1600, 3) and image.dtype == np.uint8 and image.std() > 10


@pytest.mark.parametrize("reader", [read_image, image_size])
def test_unreadable_files_name_the_file(tmp_path, reader):
    (tmp_path / "broken.jpg").write_bytes(b"this is not an image")
    with pytest.raises(AarmvsError) as caught:
        reader(tmp_path / "broken.jpg")
    assert str(tmp_path / "broken.jpg") in str(caught.value)
    with pytest.raises(AarmvsError, match="missing.png"):
        reader(tmp_path / "missing.png")


def test_write_refuses_unsupported_arrays(tmp_path):
    with pytest.raises(ValueError):
        write_image(tmp_path / "f.png", np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError):
        write_image(tmp_path / "j.jpg", np.zeros((4, 4), np.uint16))
    assert not list(tmp_path.iterdir())
