"""PLY: binary round trips with and without colours/normals, ascii and big-endian reads, speed."""

import time

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.ply import PointCloud, check_usable_cloud, read_ply, write_ply


def _cloud(n=1000, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, 3)) * 100
    colors = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    normals = rng.normal(size=(n, 3))
    return points, colors, normals


@pytest.mark.parametrize("with_colors", [False, True])
@pytest.mark.parametrize("with_normals", [False, True])
def test_round_trip(tmp_path, with_colors, with_normals):
    points, colors, normals = _cloud()
    write_ply(tmp_path / "c.ply", points, colors if with_colors else None, normals if with_normals else None)
    cloud = read_ply(tmp_path / "c.ply")
    assert cloud.points.dtype == np.float32
    assert np.array_equal(cloud.points, points.astype(np.float32))
    assert (cloud.colors is not None) == with_colors and (cloud.normals is not None) == with_normals
    if with_colors:
        assert cloud.colors.dtype == np.uint8 and np.array_equal(cloud.colors, colors)
    if with_normals:
        assert np.array_equal(cloud.normals, normals.astype(np.float32))


def test_float64_round_trip_is_exact(tmp_path):
    points, _, _ = _cloud()
    write_ply(tmp_path / "d.ply", points, dtype=np.float64)
    assert "property double x" in (tmp_path / "d.ply").read_bytes()[:200].decode("ascii", "replace")
    assert np.array_equal(read_ply(tmp_path / "d.ply").points, points)


def test_header_is_standard(tmp_path):
    write_ply(tmp_path / "h.ply", np.zeros((2, 3)), np.zeros((2, 3), np.uint8))
    header = (tmp_path / "h.ply").read_bytes().split(b"end_header\n")[0].decode().splitlines()
    assert header == [
        "ply", "format binary_little_endian 1.0", "element vertex 2",
        "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue",
    ]  # fmt: skip


def test_streamed_pieces_read_back_in_order_with_a_header_of_fixed_length(tmp_path):
    from aarmvs.io.ply import PlyWriter

    rng = np.random.default_rng(0)
    pieces = [(rng.normal(size=(n, 3)).astype(np.float32), rng.integers(0, 256, (n, 3), dtype=np.uint8),
               rng.normal(size=(n, 3)).astype(np.float32)) for n in (5, 0, 1234)]
    path = tmp_path / "s.ply"
    with PlyWriter(path, colors=True, normals=True) as writer:
        assert len(writer.header(0)) == len(writer.header(10**19))
        for points, colors, normals in pieces:
            writer.add(points, colors, normals)
        assert not path.exists()  # only once the block ends
    cloud = read_ply(path)
    assert np.array_equal(cloud.points, np.concatenate([p[0] for p in pieces]))
    assert np.array_equal(cloud.colors, np.concatenate([p[1] for p in pieces]))
    assert np.array_equal(cloud.normals, np.concatenate([p[2] for p in pieces]))
    header = path.read_bytes().split(b"end_header\n")[0].decode().splitlines()
    assert header[2] == "element vertex 1239" and header[-1].rstrip() == "comment written by aarmvs"


def test_a_failed_stream_leaves_no_file_and_the_old_one_stays(tmp_path):
    from aarmvs.io.ply import PlyWriter

    path = tmp_path / "s.ply"
    write_ply(path, np.ones((3, 3)))
    with pytest.raises(RuntimeError):
        with PlyWriter(path, colors=False, normals=False) as writer:
            writer.add(np.zeros((10, 3)))
            raise RuntimeError("stopped")
    with pytest.raises(ValueError, match="2 points added, 3 declared"):
        with PlyWriter(path, colors=False, normals=False, count=3) as writer:
            writer.add(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="colours"):
        with PlyWriter(path, colors=True, normals=False) as writer:
            writer.add(np.zeros((2, 3)))
    assert np.array_equal(read_ply(path).points, np.ones((3, 3))) and [p.name for p in tmp_path.iterdir()] == ["s.ply"]


def test_reads_ascii_and_faces(tmp_path):
    text = (
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0 255 0 0\n1 0 0 0 255 0\n0 1.5 0 0 0 255\n3 0 1 2\n"
    )
    (tmp_path / "a.ply").write_text(text)
    cloud = read_ply(tmp_path / "a.ply")
    assert cloud.points.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1.5, 0]]
    assert cloud.colors.tolist() == [[255, 0, 0], [0, 255, 0], [0, 0, 255]] and cloud.normals is None


def test_reads_big_endian_binary(tmp_path):
    header = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 2\n"
        b"property double x\nproperty double y\nproperty double z\nend_header\n"
    )
    body = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], dtype=">f8").tobytes()
    (tmp_path / "b.ply").write_bytes(header + body)
    assert read_ply(tmp_path / "b.ply").points.tolist() == [[1, 2, 3], [4, 5, 6]]


def test_million_points_in_about_a_second(tmp_path):
    points, colors, normals = _cloud(1_000_000, seed=1)
    start = time.perf_counter()
    write_ply(tmp_path / "big.ply", points, colors, normals)
    cloud = read_ply(tmp_path / "big.ply")
    elapsed = time.perf_counter() - start
    assert len(cloud) == 1_000_000 and np.array_equal(cloud.colors, colors)
    assert elapsed < 3.0, f"1e6 points took {elapsed:.2f} s to write and read"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"not a ply\n", "not a PLY file"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n", "no 'end_header'"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n" + b"\0" * 12, "promises 2 vertex records (24 bytes or more)"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex 9999999999\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n" + b"\0" * 12, "promises 9,999,999,999 vertex records"),
        (b"ply\nformat ascii 1.0\nelement vertex 9999999999\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n0 0 0\n", "promises 9,999,999,999 vertex records"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float x\n"
         b"property float z\nend_header\n" + b"\0" * 12, "declares property 'x' twice"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex -1\nproperty float x\nend_header\n",
         "the count must be a whole number"),
        (b"ply\nformat ascii 1.0\nelement vertex 0\nelement vertex 0\nend_header\n", "declares element 'vertex' twice"),
        (b"ply\nformat weird 1.0\nelement vertex 0\nend_header\n", "unknown PLY format"),
        (b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", "no 'vertex' element"),
    ],
)  # fmt: skip
def test_malformed(tmp_path, data, message):
    (tmp_path / "bad.ply").write_bytes(data)
    with pytest.raises(AarmvsError) as caught:
        read_ply(tmp_path / "bad.ply")
    assert str(tmp_path / "bad.ply") in str(caught.value) and message in str(caught.value)


def test_point_cloud_checks_shapes():
    with pytest.raises(ValueError):
        PointCloud(np.zeros((4, 3)), colors=np.zeros((3, 3)))


def test_every_element_count_is_checked_against_the_file_size_before_reading(tmp_path):
    """A face element after the vertices that claims 10^9 faces is refused, not allocated (plyfile path)."""
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
              b"property float z\nelement face 1000000000\nproperty list uchar int vertex_indices\nend_header\n")
    (tmp_path / "faces.ply").write_bytes(header + b"\0" * 12 + b"\3" + b"\0" * 12)
    with pytest.raises(AarmvsError, match="promises 1,000,000,000 face records"):
        read_ply(tmp_path / "faces.ply")


@pytest.mark.parametrize(("points", "message"), [
    (np.zeros((0, 3)), "has 0 points; at least 1 needed"),
    (np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]), "1 of 2 points have NaN or infinite coordinates"),
    (np.array([[np.inf, 0.0, 0.0]]), "1 of 1 points have NaN or infinite coordinates"),
])  # fmt: skip
def test_unusable_clouds_are_named(tmp_path, points, message):
    write_ply(tmp_path / "cloud.ply", points)
    with pytest.raises(AarmvsError, match=message) as caught:
        check_usable_cloud(read_ply(tmp_path / "cloud.ply"), tmp_path / "cloud.ply")
    assert str(tmp_path / "cloud.ply") in str(caught.value)


def test_a_usable_cloud_passes_unchanged(tmp_path):
    write_ply(tmp_path / "cloud.ply", np.eye(3), normals=np.eye(3))
    cloud = read_ply(tmp_path / "cloud.ply")
    assert check_usable_cloud(cloud, tmp_path / "cloud.ply", min_points=3) is cloud
