"""Images: PNG 8/16-bit, JPEG, grey/RGBA/palette conversion, header-only size, bad files."""

import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from aarmvs.errors import AarmvsError
from aarmvs.io.images import decode_png, image_size, read_image, write_image
from tests.support import SHARED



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


def test_png_decoder_matches_pillow_on_every_filter(tmp_path):
    # Pillow's own encoder picks None/Sub/Up/Paeth per row; the decoder must agree with Pillow.
    v, u = np.mgrid[0:60, 0:80]
    colour = np.stack([u * 3 % 256, v * 7 % 256, (u * v) // 5 % 256], axis=-1).astype(np.uint8)
    colour[20:40, 20:40] = np.random.default_rng(1).integers(0, 256, size=(20, 20, 3))
    grey16 = ((u * v * 37) % 65536).astype(np.uint16)
    for name, array in (("c8.png", colour), ("g16.png", grey16)):
        Image.fromarray(array).save(tmp_path / name)
        decoded = decode_png((tmp_path / name).read_bytes(), tmp_path / name)
        assert np.array_equal(decoded.reshape(array.shape), np.asarray(Image.open(tmp_path / name)))
    # The Average filter, by hand: rows [10 20 30] and [40 50 60], 8-bit grey.
    rows = bytes([3, 10, 15, 20, 3, 35, 20, 20])
    assert decode_png(_png(3, 2, 8, 0, rows), tmp_path / "avg.png")[..., 0].tolist() == [[10, 20, 30], [40, 50, 60]]


def test_png_decoder_rejects_bad_data(tmp_path):
    with pytest.raises(AarmvsError, match="unknown filter 7"):
        decode_png(_png(1, 1, 8, 0, bytes([7, 0])), tmp_path / "f.png")
    with pytest.raises(AarmvsError, match="truncated PNG"):
        decode_png(_png(2, 2, 16, 2, b"\x00" * 13)[:-20], tmp_path / "t.png")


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
