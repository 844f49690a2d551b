"""Image files (PNG 8/16-bit, JPEG, and whatever else Pillow reads) as RGB arrays.

``read_image`` always returns ``(H, W, 3)``: grey images are repeated into three channels and
alpha is dropped. 8-bit files give uint8; 16-bit PNGs give uint16. Pillow reads 16-bit *colour*
PNGs as 8-bit, so those (RGB and RGBA, not interlaced) are decoded and written here with ``zlib``;
the Average and Paeth row filters are undone in pure Python (a few seconds per megapixel).
EXIF orientation is ignored on purpose: calibrations refer to the stored pixel grid.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_path

JPEG_QUALITY = 95
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_SIXTEEN_BIT_GREY_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I")


def read_image(path: str | Path) -> np.ndarray:
    """Reads an image as ``(H, W, 3)`` RGB: uint8, or uint16 for 16-bit PNGs."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if _is_sixteen_bit_colour_png(path):
        return _read_png16_colour(path)
    try:
        with Image.open(path) as image:
            image.load()
            return _to_rgb_array(image, path)
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError, Image.DecompressionBombError) as error:
        raise file_error(path, f"cannot read image ({error})") from None


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of an image file, from its header only."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as image:
            return image.size
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError) as error:
        raise file_error(path, f"cannot read image ({error})") from None


def write_image(path: str | Path, array: np.ndarray, quality: int = JPEG_QUALITY) -> None:
    """Writes ``(H, W)`` or ``(H, W, 3)`` uint8 (any format by suffix) or uint16 (PNG only) atomically.

    A uint16 image whose three channels are equal is stored as 16-bit grey, else as 16-bit RGB.
    """
    from PIL import Image

    array = np.asarray(array)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] != 3):
        raise ValueError(f"images are (H, W) or (H, W, 3), got shape {array.shape}")
    suffix = Path(path).suffix.lower()
    if array.dtype == np.uint16:
        if suffix != ".png":
            raise ValueError(f"16-bit images can only be written as PNG, not {suffix!r}")
        if array.ndim == 3:
            if not (np.array_equal(array[..., 0], array[..., 1]) and np.array_equal(array[..., 0], array[..., 2])):
                with atomic_path(path) as temporary:
                    temporary.write_bytes(_encode_png16_rgb(array))
                return
            array = array[..., 0]
        image = Image.fromarray(np.ascontiguousarray(array, dtype="<u2").view(np.uint16))
    elif array.dtype == np.uint8:
        image = Image.fromarray(np.ascontiguousarray(array))
    else:
        raise ValueError(f"images must be uint8 or uint16, got {array.dtype}")
    options = {"quality": int(quality)} if suffix in (".jpg", ".jpeg") else {}
    with atomic_path(path) as temporary:
        image.save(temporary, **options)


def _to_rgb_array(image, path: Path) -> np.ndarray:
    """A Pillow image as ``(H, W, 3)``: grey repeated, palette expanded, alpha dropped."""
    mode = image.mode
    if mode in _SIXTEEN_BIT_GREY_MODES:
        grey = np.asarray(image)
        if grey.dtype != np.uint16:
            if grey.min(initial=0) < 0 or grey.max(initial=0) > 65535:
                raise file_error(path, f"{mode} image values do not fit 16 bits")
            grey = grey.astype(np.uint16)
        return np.repeat(grey[..., None], 3, axis=2)
    if mode in ("F", "I;32"):
        raise file_error(path, f"floating-point or 32-bit images (mode {mode}) are not supported")
    if mode != "RGB":
        image = image.convert("RGB")
    return np.asarray(image, dtype=np.uint8).copy()


def _is_sixteen_bit_colour_png(path: Path) -> bool:
    """Whether ``path`` is a 16-bit RGB/RGBA PNG (by its IHDR chunk)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(26)
    except OSError as error:
        raise file_error(path, f"cannot read image ({error})") from None
    if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return False
    bit_depth, colour_type = struct.unpack(">BB", head[24:26])
    return bit_depth == 16 and colour_type in (2, 6)


# A minimal PNG codec for what Pillow cannot do (16-bit colour) -------------------------------------------
def _png_chunks(data: bytes, path: Path) -> list[tuple[bytes, bytes]]:
    chunks, offset = [], 8
    while offset + 12 <= len(data):
        (length,) = struct.unpack(">I", data[offset : offset + 4])
        kind, body = data[offset + 4 : offset + 8], data[offset + 8 : offset + 8 + length]
        if len(body) != length:
            break
        chunks.append((kind, body))
        offset += 12 + length
        if kind == b"IEND":
            return chunks
    raise file_error(path, "cannot read image (truncated PNG)")


def decode_png(data: bytes, path: Path) -> np.ndarray:
    """Decodes a non-interlaced 8- or 16-bit grey/RGB/grey-alpha/RGBA PNG to ``(H, W, C)``."""
    chunks = _png_chunks(data, path)
    width, height, bit_depth, colour_type, _, _, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(colour_type)
    if channels is None or bit_depth not in (8, 16) or interlace:
        raise file_error(path, f"unsupported PNG (colour type {colour_type}, {bit_depth} bits, interlace {interlace})")
    try:
        raw = zlib.decompress(b"".join(body for kind, body in chunks if kind == b"IDAT"))
    except zlib.error as error:
        raise file_error(path, f"cannot read image (corrupt PNG data: {error})") from None
    bpp = channels * bit_depth // 8
    stride = width * bpp
    if len(raw) < height * (stride + 1):
        raise file_error(path, "cannot read image (truncated PNG data)")
    pixels = _unfilter(np.frombuffer(raw, np.uint8, count=height * (stride + 1)).reshape(height, stride + 1), bpp, path)
    dtype = np.dtype(">u2") if bit_depth == 16 else np.dtype(np.uint8)
    return pixels.view(dtype).reshape(height, width, channels).astype(dtype.newbyteorder("="))


def _unfilter(rows: np.ndarray, bpp: int, path: Path) -> np.ndarray:
    """Undoes the per-row PNG filters (None, Sub, Up, Average, Paeth)."""
    height, stride = rows.shape[0], rows.shape[1] - 1
    out = np.zeros((height, stride), np.uint8)
    previous = np.zeros(stride, np.uint8)
    for y in range(height):
        kind, line = rows[y, 0], rows[y, 1:]
        if kind == 0:
            out[y] = line
        elif kind == 1:
            out[y] = np.cumsum(line.reshape(-1, bpp), axis=0, dtype=np.uint8).reshape(-1)
        elif kind == 2:
            out[y] = line + previous
        elif kind in (3, 4):
            out[y] = _unfilter_sequential(line.tolist(), previous.tolist(), bpp, kind == 4)
        else:
            raise file_error(path, f"cannot read image (PNG row {y} has unknown filter {kind})")
        previous = out[y]
    return out


def _unfilter_sequential(line: list[int], above: list[int], bpp: int, paeth: bool) -> list[int]:
    """The Average or Paeth filter of one row, byte by byte."""
    current = [0] * len(line)
    for x, value in enumerate(line):
        left = current[x - bpp] if x >= bpp else 0
        if paeth:
            upper_left = above[x - bpp] if x >= bpp else 0
            estimate = left + above[x] - upper_left
            da, db, dc = abs(estimate - left), abs(estimate - above[x]), abs(estimate - upper_left)
            predictor = left if da <= db and da <= dc else (above[x] if db <= dc else upper_left)
        else:
            predictor = (left + above[x]) >> 1
        current[x] = (value + predictor) & 0xFF
    return current


def _read_png16_colour(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except OSError as error:
        raise file_error(path, f"cannot read image ({error})") from None
    return decode_png(data, path)[..., :3]


def _encode_png16_rgb(array: np.ndarray) -> bytes:
    """A 16-bit RGB PNG (filter None on every row)."""
    height, width = array.shape[:2]
    rows = np.zeros((height, 1 + width * 6), np.uint8)
    rows[:, 1:] = np.ascontiguousarray(array, dtype=">u2").view(np.uint8).reshape(height, -1)

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    header = struct.pack(">IIBBBBB", width, height, 16, 2, 0, 0, 0)
    pixels = chunk(b"IDAT", zlib.compress(rows.tobytes(), 6))
    return _PNG_SIGNATURE + chunk(b"IHDR", header) + pixels + chunk(b"IEND", b"")


def check_image_file(path: str | Path) -> None:
    """Raises :class:`AarmvsError` naming ``path`` when the file is not a complete image, mostly without
    decoding it: a PNG's chunk checksums up to IEND, a JPEG ending in its end marker (others, and JPEGs
    with data after the marker, are decoded)."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".png" and not _is_sixteen_bit_colour_png(path):
            with Image.open(path) as image:
                image.verify()
            return
        if suffix in (".jpg", ".jpeg"):
            with open(path, "rb") as handle:
                handle.seek(max(0, path.stat().st_size - 2))
                if handle.read() == b"\xff\xd9":
                    return
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError) as error:
        raise file_error(path, f"cannot read image ({error})") from None
    read_image(path)
