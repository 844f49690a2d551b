"""Image files (PNG 8/16-bit, JPEG, and whatever else Pillow reads) as RGB arrays.

``read_image`` always returns ``(H, W, 3)``: grey images are repeated into three channels and
alpha is dropped. 8-bit files give uint8; 16-bit PNGs give uint16. Pillow reads 16-bit *colour*
PNGs as 8-bit, so those (RGB and RGBA) are read and written with imagecodecs (libpng): about 0.1 s
to read and 0.4 s to write a 1000x1000 16-bit RGB PNG (``benchmarks/bench_png16.py``; a Python
decoder of the PNG row filters needs about 5.5 s for the same file). EXIF orientation is ignored on
purpose: calibrations refer to the stored pixel grid.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_path
from aarmvs.limits import MAX_IMAGE_PIXELS

#: Set to a number of pixels to read larger images (``--max-image-pixels`` sets it, for worker processes too;
#: the CLI names it as ``aarmvs.cli.MAX_PIXELS_ENV``).
MAX_PIXELS_ENV = "AARMVS_MAX_IMAGE_PIXELS"

JPEG_QUALITY = 95
#: zlib level of 16-bit colour PNGs (3: about 4x faster to write than 6, files about 2% larger).
PNG16_LEVEL = 3
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_SIXTEEN_BIT_GREY_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I")


def max_image_pixels() -> int:
    """The most pixels an image file may have: :data:`MAX_PIXELS_ENV` if set, else
    :data:`aarmvs.limits.MAX_IMAGE_PIXELS`."""
    text = os.environ.get(MAX_PIXELS_ENV, "").strip()
    return int(text) if text.isdigit() and int(text) > 0 else MAX_IMAGE_PIXELS


def check_pixels(path: Path, width: int, height: int) -> None:
    """Refuses an image whose header declares more than :func:`max_image_pixels` pixels (a decompression
    bomb: a small file that decodes to gigabytes), before it is decoded."""
    limit = max_image_pixels()
    if width * height > limit:
        raise file_error(path, f"the image is {width}x{height} = {width * height:,} pixels, more than the "
                         f"{limit:,} accepted (raise it with --max-image-pixels or {MAX_PIXELS_ENV})")


def read_image(path: str | Path) -> np.ndarray:
    """Reads an image as ``(H, W, 3)`` RGB: uint8, or uint16 for 16-bit PNGs; an image larger than
    :func:`max_image_pixels` is refused before it is decoded."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if _is_sixteen_bit_colour_png(path):
        return _read_png16_colour(path)
    Image.MAX_IMAGE_PIXELS = None  # check_pixels is the guard (Pillow's would warn, then raise, at its own limit)
    try:
        with Image.open(path) as image:
            check_pixels(path, *image.size)
            image.load()
            return _to_rgb_array(image, path)
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError, Image.DecompressionBombError) as error:
        raise file_error(path, f"cannot read image ({error})") from None


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of an image file, from its header only."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    Image.MAX_IMAGE_PIXELS = None
    try:
        with Image.open(path) as image:
            check_pixels(path, *image.size)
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
                    temporary.write_bytes(_imagecodecs(path).png_encode(np.ascontiguousarray(array), level=PNG16_LEVEL))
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
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", head[16:26])
    if bit_depth == 16 and colour_type in (2, 6):
        check_pixels(path, width, height)
        return True
    return False


# 16-bit colour PNGs, which Pillow cannot hold ---------------------------------------------------------
def _imagecodecs(path: Path):
    try:
        import imagecodecs
    except ImportError:
        raise file_error(path, "16-bit colour PNGs need imagecodecs: pip install imagecodecs") from None
    return imagecodecs


def _read_png16_colour(path: Path) -> np.ndarray:
    codecs = _imagecodecs(path)
    try:
        data = path.read_bytes()
        pixels = codecs.png_decode(data)
    except OSError as error:
        raise file_error(path, f"cannot read image ({error})") from None
    except codecs.PngError as error:
        raise file_error(path, f"cannot read image (corrupt PNG: {error})") from None
    return np.ascontiguousarray(pixels[..., :3])


def check_image_file(path: str | Path) -> None:
    """Raises :class:`AarmvsError` naming ``path`` when the file is not a complete image, mostly without
    decoding it: a PNG's chunk checksums up to IEND, a JPEG ending in its end marker (others, and JPEGs
    with data after the marker, are decoded)."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".png" and not _is_sixteen_bit_colour_png(path):
            Image.MAX_IMAGE_PIXELS = None
            with Image.open(path) as image:
                check_pixels(path, *image.size)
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
