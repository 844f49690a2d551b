"""Images: PNG 8/16-bit, JPEG, grey/RGBA/palette conversion, header-only size, bad files."""

import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from aarmvs.errors import AarmvsError
from aarmvs.io.images import image_size, read_image, write_image
from tests.support import SHARED, write_png_header_only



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


def _png(width, height, bit_depth, colour_type, rows: bytes) -> bytes:
    """A PNG from already filtered rows (each row starts with its filter byte)."""

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def test_png_16bit_colour_round_trip_is_not_truncated(tmp_path):
    rng = np.random.default_rng(5)
    image = rng.integers(0, 65536, size=(20, 30, 3), dtype=np.uint16)
    write_image(tmp_path / "c16.png", image)
    back = read_image(tmp_path / "c16.png")
    assert back.dtype == np.uint16 and np.array_equal(back, image)
    # Pillow sees the same file as 8-bit: the high bytes.
    assert np.array_equal(np.asarray(Image.open(tmp_path / "c16.png")), (image >> 8).astype(np.uint8))


def test_png_16bit_rgba_hand_built_drops_alpha(tmp_path):
    pixels = np.array([[[1, 2, 3, 4], [65535, 256, 0, 9]]], dtype=">u2")
    (tmp_path / "a.png").write_bytes(_png(2, 1, 16, 6, b"\x00" + pixels.tobytes()))
    assert read_image(tmp_path / "a.png").tolist() == [[[1, 2, 3], [65535, 256, 0]]]


def test_png_16bit_colour_rows_with_every_filter(tmp_path):
    # Rows filtered by hand with None, Sub, Up, Average and Paeth over 16-bit RGB (6 bytes per pixel).
    v, u = np.mgrid[0:5, 0:4]
    image = np.stack([u * 9000 + v, v * 7000 + 3 * u, (u * v * 1111) % 65536], axis=-1).astype(">u2")
    raw = image.view(np.uint8).reshape(5, -1).astype(np.int64)
    rows, previous = [], np.zeros(raw.shape[1], np.int64)
    for kind, line in enumerate(raw):
        left = np.concatenate([np.zeros(6, np.int64), line[:-6]])
        upper_left = np.concatenate([np.zeros(6, np.int64), previous[:-6]])
        estimate = left + previous - upper_left
        da, db, dc = np.abs(estimate - left), np.abs(estimate - previous), np.abs(estimate - upper_left)
        paeth = np.where((da <= db) & (da <= dc), left, np.where(db <= dc, previous, upper_left))
        predictor = [np.zeros_like(line), left, previous, (left + previous) // 2, paeth][kind]
        filtered = (line - predictor) % 256  # the encoder predicts from the unfiltered bytes
        rows.append(bytes([kind]) + bytes(filtered.astype(np.uint8)))
        previous = line
    (tmp_path / "f.png").write_bytes(_png(4, 5, 16, 2, b"".join(rows)))
    assert np.array_equal(read_image(tmp_path / "f.png"), image.astype(np.uint16))


def test_corrupt_16bit_colour_png_is_one_clear_error(tmp_path):
    (tmp_path / "t.png").write_bytes(_png(2, 2, 16, 2, b"\x00" * 13)[:-20])
    with pytest.raises(AarmvsError, match="t.png: cannot read image"):
        read_image(tmp_path / "t.png")
    (tmp_path / "f.png").write_bytes(_png(1, 1, 16, 2, bytes([7]) + b"\x00" * 6))
    with pytest.raises(AarmvsError, match="f.png: cannot read image"):
        read_image(tmp_path / "f.png")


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
    with pytest.raises(ValueError):
        write_image(tmp_path / "two.png", np.zeros((4, 4, 2), np.uint8))
    assert not list(tmp_path.iterdir())


def test_an_image_past_the_pixel_limit_is_refused_before_decoding(tmp_path, monkeypatch):
    from aarmvs.io.images import MAX_PIXELS_ENV, check_image_file, image_size

    bomb = tmp_path / "bomb.png"
    write_png_header_only(bomb, 100_000, 100_000)
    for reader in (read_image, image_size, check_image_file):
        with pytest.raises(AarmvsError, match=r"the image is 100000x100000 = 10,000,000,000 pixels") as caught:
            reader(bomb)
        assert str(caught.value).startswith(f"{bomb}: ") and "--max-image-pixels" in str(caught.value)
    small = tmp_path / "small.png"
    write_image(small, np.zeros((30, 40, 3), np.uint8))
    monkeypatch.setenv(MAX_PIXELS_ENV, "1000")
    with pytest.raises(AarmvsError, match="40x30 = 1,200 pixels, more than the 1,000 accepted"):
        read_image(small)
    monkeypatch.setenv(MAX_PIXELS_ENV, "1200")
    assert read_image(small).shape == (30, 40, 3)
