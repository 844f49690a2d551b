"""Point clouds as PLY files.

Writing is always binary little-endian: ``x y z`` (float32, or float64 on request), then optional
``nx ny nz`` (same type) and ``red green blue`` (uchar). Reading handles binary (either byte order)
and ascii files. Binary files whose ``vertex`` element comes first and has no list properties are
read with one ``numpy`` call (millions of points per second); anything else goes through
``plyfile``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_path

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_BYTE_ORDERS = {"binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass(frozen=True)
class PointCloud:
    """Points ``(N, 3)`` with optional colours ``(N, 3)`` uint8 and normals ``(N, 3)``."""

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        points = np.asarray(self.points)
        if points.ndim != 2 or points.shape[1] != 3 or not np.issubdtype(points.dtype, np.floating):
            points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        object.__setattr__(self, "points", points)
        for name in ("colors", "normals"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.uint8 if name == "colors" else None)
                if value.shape != points.shape:
                    raise ValueError(f"{name} must have shape {points.shape}, got {value.shape}")
                object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.points)


def write_ply(
    path: str | Path,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    dtype: type | np.dtype = np.float32,
) -> None:
    """Writes a binary little-endian PLY atomically; ``dtype`` is float32 or float64 for xyz/normals."""
    cloud = PointCloud(points, colors, normals)
    with PlyWriter(path, colors=cloud.colors is not None, normals=cloud.normals is not None, dtype=dtype,
                   count=len(cloud)) as writer:
        writer.add(cloud.points, cloud.colors, cloud.normals)


#: Points per record block that :class:`PlyWriter` converts and writes at once.
WRITE_BLOCK_POINTS = 1 << 20


class PlyWriter:
    """A binary little-endian PLY written piece by piece (``add``), atomically: the file appears under its
    name only when the ``with`` block ends without an error, holding every piece in order.

    With ``count`` unknown (None) the header's vertex count is written last: a padding comment keeps
    the header the same length whatever the count, so the points go straight to the file and are
    never held together. With ``count`` given the header is the plain one, and a different number of
    points added is an error.
    """

    def __init__(self, path: str | Path, colors: bool, normals: bool, dtype: type | np.dtype = np.float32,
                 count: int | None = None) -> None:
        real = np.dtype(dtype).newbyteorder("<")
        if real.kind != "f" or real.itemsize not in (4, 8):
            raise ValueError(f"PLY coordinates must be float32 or float64, got {dtype}")
        self.path, self.colors, self.normals = Path(path), colors, normals
        fields = [(name, real) for name in ("x", "y", "z")]
        if normals:
            fields += [(name, real) for name in ("nx", "ny", "nz")]
        if colors:
            fields += [(name, np.dtype(np.uint8)) for name in ("red", "green", "blue")]
        self.record = np.dtype(fields)
        self.count = 0
        self.declared = count
        self._atomic = None
        self._handle = None

    def header(self, count: int) -> bytes:
        """The header for ``count`` points, always as long as for the largest count (20 digits)."""
        type_name = "float" if self.record["x"].itemsize == 4 else "double"
        lines = ["ply", "format binary_little_endian 1.0", f"element vertex {count}"]
        lines += [f"property {type_name if self.record[name].kind == 'f' else 'uchar'} {name}"
                  for name in self.record.names]
        if self.declared is None:
            lines.append("comment written by aarmvs" + " " * (20 - len(str(count))))
        return ("\n".join([*lines, "end_header"]) + "\n").encode("ascii")

    def __enter__(self) -> "PlyWriter":
        self._atomic = atomic_path(self.path)
        temporary = self._atomic.__enter__()
        try:
            self._handle = open(temporary, "wb")
            self._handle.write(self.header(self.declared or 0))
        except BaseException:
            self._atomic.__exit__(*sys.exc_info())
            raise
        return self

    def add(self, points: np.ndarray, colors: np.ndarray | None = None, normals: np.ndarray | None = None) -> None:
        """Appends ``(n, 3)`` points (and their ``(n, 3)`` uint8 colours and normals, as the writer was made for)."""
        if (colors is not None) != self.colors or (normals is not None) != self.normals:
            raise ValueError(f"this PLY takes colours: {self.colors}, normals: {self.normals}")
        cloud = PointCloud(points, colors, normals)
        for start in range(0, len(cloud), WRITE_BLOCK_POINTS):
            part = slice(start, start + WRITE_BLOCK_POINTS)
            records = np.empty(len(cloud.points[part]), dtype=self.record)
            for axis, name in enumerate("xyz"):
                records[name] = cloud.points[part, axis]
            if cloud.normals is not None:
                for axis, name in enumerate(("nx", "ny", "nz")):
                    records[name] = cloud.normals[part, axis]
            if cloud.colors is not None:
                for axis, name in enumerate(("red", "green", "blue")):
                    records[name] = cloud.colors[part, axis]
            records.tofile(self._handle)
        self.count += len(cloud)

    def __exit__(self, kind, value, traceback) -> bool:
        mismatch = None
        try:
            if kind is None and self.declared is not None and self.count != self.declared:
                mismatch = ValueError(f"{self.path}: {self.count} points added, {self.declared} declared")
            elif kind is None:
                self._handle.seek(0)
                self._handle.write(self.header(self.count))
        finally:
            self._handle.close()
        if mismatch is not None:
            self._atomic.__exit__(ValueError, mismatch, None)  # the temporary is removed
            raise mismatch
        return bool(self._atomic.__exit__(kind, value, traceback))


def read_ply(path: str | Path) -> PointCloud:
    """Reads the ``vertex`` element of a PLY file (binary or ascii) into a :class:`PointCloud`."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            header_lines, header_size = _read_header(handle, path)
    except OSError as error:
        raise file_error(path, f"cannot read PLY file ({error})") from None
    fmt, elements = _parse_header(header_lines, path)
    _check_counts(path, fmt, elements, header_size)
    vertex = _fast_vertex_records(path, fmt, elements, header_size)
    if vertex is None:
        vertex = _plyfile_vertex_records(path)
    return _cloud_from_records(vertex, path)


def _read_header(handle, path: Path) -> tuple[list[str], int]:
    if handle.readline().strip() != b"ply":
        raise file_error(path, "not a PLY file (first line is not 'ply')")
    lines: list[str] = []
    while True:
        raw = handle.readline()
        if not raw:
            raise file_error(path, "PLY header has no 'end_header' line")
        line = raw.decode("ascii", errors="replace").strip()
        if line == "end_header":
            return lines, handle.tell()
        lines.append(line)


def _parse_header(lines: list[str], path: Path) -> tuple[str, list[tuple[str, int, list[tuple[str, str | None]]]]]:
    """The format and ``[(element, count, [(property, type or None for lists)])]``."""
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, str | None]]]] = []
    for line in lines:
        tokens = line.split()
        if not tokens or tokens[0] in ("comment", "obj_info"):
            continue
        if tokens[0] == "format" and len(tokens) >= 2:
            fmt = tokens[1]
        elif tokens[0] == "element" and len(tokens) == 3:
            if not tokens[2].isdigit():
                raise file_error(path, f"bad PLY header line {line!r} (the count must be a whole number >= 0)")
            if any(name == tokens[1] for name, _, _ in elements):
                raise file_error(path, f"PLY header declares element {tokens[1]!r} twice")
            elements.append((tokens[1], int(tokens[2]), []))
        elif tokens[0] == "property" and elements and len(tokens) >= 3:
            name = tokens[-1]
            if any(prop == name for prop, _ in elements[-1][2]):
                raise file_error(path, f"PLY element {elements[-1][0]!r} declares property {name!r} twice")
            if tokens[1] == "list" and len(tokens) == 5 and tokens[2] in _PLY_TYPES and tokens[3] in _PLY_TYPES:
                elements[-1][2].append((name, None))
            elif len(tokens) == 3 and tokens[1] in _PLY_TYPES:
                elements[-1][2].append((name, _PLY_TYPES[tokens[1]]))
            else:
                raise file_error(path, f"bad PLY header line {line!r}")
        else:
            raise file_error(path, f"bad PLY header line {line!r}")
    if fmt not in ("ascii", *_BYTE_ORDERS):
        raise file_error(path, f"unknown PLY format {fmt!r}")
    if not any(name == "vertex" for name, _, _ in elements):
        raise file_error(path, "PLY file has no 'vertex' element")
    return fmt, elements


def _check_counts(path: Path, fmt: str, elements, header_size: int) -> None:
    """Refuses headers whose element counts need more bytes than the file has, before anything is
    allocated: each binary record takes its fixed properties' bytes (a list at least its length field),
    each ascii value at least two characters (a digit and a separator)."""
    available = max(path.stat().st_size - header_size, 0)
    needed = 0
    for name, count, properties in elements:
        if fmt in _BYTE_ORDERS:
            per_record = sum(np.dtype(kind).itemsize if kind else 1 for _, kind in properties)
        else:
            per_record = 2 * len(properties)
        needed += count * per_record
        if needed > available:
            raise file_error(path, f"the PLY header promises {count:,} {name} records ({needed:,} bytes or more) "
                             f"but the file holds {available:,} bytes after it (truncated or a crafted header)")


def _fast_vertex_records(path: Path, fmt: str, elements, header_size: int) -> np.ndarray | None:
    """The vertex records straight from the bytes, or None when the layout needs ``plyfile``."""
    name, count, properties = elements[0]
    if fmt not in _BYTE_ORDERS or name != "vertex" or any(kind is None for _, kind in properties):
        return None
    order = _BYTE_ORDERS[fmt]
    dtype = np.dtype([(prop, order + kind) for prop, kind in properties])
    with open(path, "rb") as handle:
        handle.seek(header_size)
        records = np.fromfile(handle, dtype=dtype, count=count)
    if len(records) != count:
        raise file_error(path, f"truncated PLY data: {len(records)} of {count} vertices")
    return records


def _plyfile_vertex_records(path: Path) -> np.ndarray:
    import plyfile

    try:
        data = plyfile.PlyData.read(str(path))
        return data["vertex"].data
    except (plyfile.PlyParseError, plyfile.PlyHeaderParseError, ValueError, KeyError, EOFError) as error:
        raise file_error(path, f"malformed PLY data ({error})") from None


def check_usable_cloud(cloud: PointCloud, path: str | Path, min_points: int = 1) -> PointCloud:
    """``cloud``, refused with one line naming ``path`` when it has fewer than ``min_points`` points or
    any coordinate (or normal) is NaN or infinite."""
    if len(cloud) < min_points:
        raise file_error(path, f"the point cloud has {len(cloud)} points; at least {min_points} needed")
    for label, values in (("coordinates", cloud.points), ("normals", cloud.normals)):
        if values is not None:
            bad = int(np.count_nonzero(~np.isfinite(values).all(axis=1)))
            if bad:
                raise file_error(path, f"{bad:,} of {len(cloud):,} points have NaN or infinite {label}")
    return cloud


def _cloud_from_records(records: np.ndarray, path: Path) -> PointCloud:
    names = records.dtype.names or ()
    if not all(axis in names for axis in "xyz"):
        raise file_error(path, "PLY vertex element lacks x, y, z")
    points = _as_float(_stack(records, ("x", "y", "z")))
    normals = None
    if all(n in names for n in ("nx", "ny", "nz")):
        normals = _as_float(_stack(records, ("nx", "ny", "nz")))
    colors = None
    if all(n in names for n in ("red", "green", "blue")):
        colors = _as_uint8(_stack(records, ("red", "green", "blue")))
    return PointCloud(points, colors, normals)


def _stack(records: np.ndarray, names: tuple[str, str, str]) -> np.ndarray:
    """Three fields side by side ``(N, 3)``, in their common type and native byte order."""
    dtype = np.result_type(*(records.dtype[name] for name in names)).newbyteorder("=")
    out = np.empty((len(records), 3), dtype=dtype)
    for axis, name in enumerate(names):
        out[:, axis] = records[name]
    return out


def _as_float(values: np.ndarray) -> np.ndarray:
    """Floats stay as stored (float32 or float64); integer coordinates become float64."""
    return values if values.dtype.kind == "f" else values.astype(np.float64)


def _as_uint8(colors: np.ndarray) -> np.ndarray:
    """Colours as uint8: integers are clipped, floats in [0, 1] are scaled by 255."""
    if colors.dtype.kind == "f":
        scale = 255.0 if colors.size and colors.max() <= 1.0 else 1.0
        return np.clip(np.rint(colors * scale), 0, 255).astype(np.uint8)
    return np.clip(colors, 0, 255).astype(np.uint8)
