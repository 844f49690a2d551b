"""Ray-primitive intersections against hand-computed hits, and the solid texture's filtering."""

from __future__ import annotations

import numpy as np
import pytest

from aarmvs.synthetic.shapes import Box, Cylinder, Rectangle, Sphere, rotation_x, rotation_z
from aarmvs.synthetic.texture import SolidNoise

ORIGIN = np.zeros(3)


def _ray(direction) -> np.ndarray:
    return np.asarray(direction, dtype=np.float64)[None]


def test_sphere_near_hit_and_miss():
    sphere = Sphere(centre=(0.0, 0.0, 10.0), radius=2.0)
    assert sphere.intersect(ORIGIN, _ray([0, 0, 1]))[0] == pytest.approx(8.0)
    # An unnormalised direction scales t: direction (0, 0, 2) reaches z = 8 at t = 4.
    assert sphere.intersect(ORIGIN, _ray([0, 0, 2]))[0] == pytest.approx(4.0)
    assert np.isinf(sphere.intersect(ORIGIN, _ray([1, 0, 1]))[0])
    # From inside, the far side is hit.
    assert sphere.intersect(np.array([0.0, 0.0, 10.0]), _ray([1, 0, 0]))[0] == pytest.approx(2.0)
    normal = sphere.normals(np.array([[0.0, 0.0, 8.0]]))[0]
    np.testing.assert_allclose(normal, [0, 0, -1])


def test_rotated_box_hits_the_right_face():
    # A box of half extents (1, 2, 3) rotated 90 degrees about z: its world x extent is 2.
    box = Box(centre=(0.0, 0.0, 10.0), rotation=rotation_z(90.0), half=(1.0, 2.0, 3.0))
    assert box.intersect(ORIGIN, _ray([0, 0, 1]))[0] == pytest.approx(7.0)
    origin = np.array([-5.0, 0.0, 10.0])
    assert box.intersect(origin, _ray([1, 0, 0]))[0] == pytest.approx(3.0)
    np.testing.assert_allclose(box.normals(np.array([[-2.0, 0.0, 10.0]]))[0], [-1, 0, 0], atol=1e-12)
    assert np.isinf(box.intersect(origin, _ray([-1, 0, 0]))[0])  # pointing away
    assert np.isinf(box.intersect(np.array([-5.0, 1.5, 10.0]), _ray([0, 1, 0]))[0])  # passes beside


def test_cylinder_side_and_cap():
    cylinder = Cylinder(centre=(0.0, 10.0, 0.0), radius=1.0, half_height=2.0)
    assert cylinder.intersect(ORIGIN, _ray([0, 1, 0]))[0] == pytest.approx(9.0)
    np.testing.assert_allclose(cylinder.normals(np.array([[0.0, 9.0, 0.0]]))[0], [0, -1, 0], atol=1e-12)
    # From above, straight down onto the cap at z = 2.
    assert cylinder.intersect(np.array([0.3, 10.0, 5.0]), _ray([0, 0, -1]))[0] == pytest.approx(3.0)
    np.testing.assert_allclose(cylinder.normals(np.array([[0.3, 10.0, 2.0]]))[0], [0, 0, 1], atol=1e-12)
    # Above the top, horizontally: a miss.
    assert np.isinf(cylinder.intersect(np.array([0.0, 0.0, 2.5]), _ray([0, 1, 0]))[0])


def test_rectangle_is_bounded_and_tilted():
    wall = Rectangle(centre=(0.0, 5.0, 0.0), rotation=rotation_x(90.0), half_x=1.0, half_y=1.0)
    assert wall.intersect(ORIGIN, _ray([0, 1, 0]))[0] == pytest.approx(5.0)
    np.testing.assert_allclose(wall.normals(np.array([[0.0, 5.0, 0.0]]))[0], [0, -1, 0], atol=1e-12)
    assert np.isinf(wall.intersect(ORIGIN, _ray([0.5, 1, 0]))[0])  # x = 2.5 at the wall: outside


def test_batched_rays_match_single_rays():
    rng = np.random.default_rng(3)
    directions = rng.normal(size=(4, 5, 3)) + np.array([0, 0, 3.0])
    sphere = Sphere(centre=(0.3, -0.2, 6.0), radius=1.5)
    batched = sphere.intersect(ORIGIN, directions)
    singles = np.array([sphere.intersect(ORIGIN, d[None])[0] for d in directions.reshape(-1, 3)])
    np.testing.assert_array_equal(batched.ravel(), singles)
    assert np.isfinite(batched).any() and np.isinf(batched).any()


def test_noise_is_seeded_band_limited_and_unit_variance():
    rng = np.random.default_rng(0)
    points = rng.uniform(-200, 200, size=(20000, 3))
    fine = np.full(len(points), 0.1)
    a = SolidNoise(7).fractal(points, 40.0, 8, fine, (0.6, 0.6, 0.6, 0.9))
    b = SolidNoise(7).fractal(points, 40.0, 8, fine, (0.6, 0.6, 0.6, 0.9))
    c = SolidNoise(8).fractal(points, 40.0, 8, fine, (0.6, 0.6, 0.6, 0.9))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(np.abs(a.mean(axis=0)) < 0.1) and np.all(np.abs(a.std(axis=0) - 1.0) < 0.25)
    # A footprint larger than the coarsest cell removes every octave: the texture is flat.
    coarse = SolidNoise(7).fractal(points, 40.0, 8, np.full(len(points), 50.0), (0.6, 0.6, 0.6, 0.9))
    np.testing.assert_allclose(coarse, 0.0, atol=1e-6)
