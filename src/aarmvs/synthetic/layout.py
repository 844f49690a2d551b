"""The DTU-like table-top layout and camera rig of the synthetic scenes (units: mm).

World frame: ``z`` up, the table top is ``z = 0``, the back wall stands at ``y = WALL_Y`` facing
``-y``, the objects stand near the origin and the cameras look at them from ``-y``, on an arc (one
row per ``MAX_VIEWS_PER_ROW`` views) ~600 mm away, 10-15 degrees apart, like DTU's sphere cap.

Every scene has: the textured table and back wall, textured boxes, spheres and a cylinder at
several depths (occluding each other between views), a thin rod (``role="thin"``, ~3 mm thick: a
few pixels at 640 px width), and a large almost uniform box (``role="low_texture"``). The seed
jitters positions, sizes, angles, colours and textures, and the cameras.
"""

from __future__ import annotations

import numpy as np

from aarmvs.geometry.camera import Camera
from aarmvs.synthetic.options import MAX_VIEWS_PER_ROW, RigOptions
from aarmvs.synthetic.render import Lighting, SceneModel, SceneObject
from aarmvs.synthetic.shapes import Box, Cylinder, Rectangle, Sphere, rotation_x, rotation_z
from aarmvs.synthetic.texture import Material

#: The back wall's plane ``y``.
WALL_Y = 200.0
#: The cameras' look-at point (above the table centre).
TARGET = (0.0, 0.0, 50.0)

# Colour pairs (linear RGB) the textured objects draw from.
_PALETTE = [
    ((0.55, 0.12, 0.06), (0.95, 0.65, 0.25)),
    ((0.05, 0.18, 0.45), (0.55, 0.75, 0.95)),
    ((0.10, 0.35, 0.08), (0.75, 0.85, 0.30)),
    ((0.40, 0.08, 0.35), (0.95, 0.60, 0.70)),
    ((0.08, 0.30, 0.30), (0.85, 0.85, 0.60)),
    ((0.30, 0.20, 0.10), (0.90, 0.80, 0.65)),
    ((0.60, 0.45, 0.05), (0.20, 0.10, 0.40)),
]


def _material(rng: np.random.Generator, colours, **overrides) -> Material:
    options = dict(
        colour_a=tuple(float(c) for c in colours[0]),
        colour_b=tuple(float(c) for c in colours[1]),
        base_cell=float(rng.uniform(25.0, 60.0)),
        octaves=8,
        contrast=float(rng.uniform(0.8, 1.0)),
        chroma=float(rng.uniform(0.1, 0.25)),
        detail=float(rng.uniform(0.8, 1.2)),
        pattern=str(rng.choice(["noise", "noise", "marble"])),
        noise_seed=int(rng.integers(0, 2**31 - 1)),
    )
    options.update(overrides)
    return Material(**options)


def build_scene_model(seed: int) -> SceneModel:
    """The table-top scene for ``seed`` (deterministic)."""
    rng = np.random.default_rng([seed, 1])
    palette = [_PALETTE[i] for i in rng.permutation(len(_PALETTE))]

    def jitter(scale: float) -> float:
        return float(rng.uniform(-scale, scale))

    objects = [
        SceneObject(
            "table",
            Rectangle(centre=(0.0, -60.0, 0.0), half_x=520.0, half_y=WALL_Y + 60.0),
            _material(rng, ((0.35, 0.22, 0.12), (0.75, 0.55, 0.35)), pattern="noise", base_cell=70.0),
            role="ground",
            casts_shadow=False,
        ),
        SceneObject(
            "wall",
            Rectangle(centre=(0.0, WALL_Y, 260.0), rotation=rotation_x(90.0), half_x=700.0, half_y=260.0),
            _material(rng, ((0.25, 0.30, 0.40), (0.85, 0.80, 0.70)), pattern="marble", base_cell=90.0),
            role="background",
            casts_shadow=False,
        ),
    ]
    low_half = (85.0 + jitter(10), 22.0, 65.0 + jitter(8))
    objects.append(
        SceneObject(
            "low_texture_box",
            Box(centre=(-40.0 + jitter(20), 140.0, low_half[2]), rotation=rotation_z(-12 + jitter(8)), half=low_half),
            Material((0.70, 0.68, 0.62), (0.73, 0.71, 0.65), base_cell=80.0, octaves=3, contrast=0.5,
                     chroma=0.01, detail=0.03, noise_seed=int(rng.integers(0, 2**31 - 1))),
            role="low_texture",
        )
    )
    box_half = (45.0 + jitter(8), 35.0 + jitter(6), 40.0 + jitter(8))
    objects.append(
        SceneObject(
            "box",
            Box(centre=(-120.0 + jitter(15), 20.0 + jitter(15), box_half[2]), rotation=rotation_z(25 + jitter(15)),
                half=box_half),
            _material(rng, palette[0]),
        )
    )
    small_half = (25.0 + jitter(4), 25.0 + jitter(4), 22.0 + jitter(4))
    objects.append(
        SceneObject(
            "small_box",
            Box(centre=(140.0 + jitter(15), 90.0 + jitter(15), small_half[2]), rotation=rotation_z(-30 + jitter(20)),
                half=small_half),
            _material(rng, palette[1]),
        )
    )
    radius = 52.0 + jitter(6)
    objects.append(
        SceneObject(
            "sphere",
            Sphere(centre=(85.0 + jitter(15), -40.0 + jitter(15), radius), radius=radius),
            _material(rng, palette[2]),
        )
    )
    small_radius = 24.0 + jitter(4)
    objects.append(
        SceneObject(
            "small_sphere",
            Sphere(centre=(-30.0 + jitter(15), -120.0 + jitter(10), small_radius), radius=small_radius),
            _material(rng, palette[3]),
        )
    )
    cylinder_half = 60.0 + jitter(10)
    objects.append(
        SceneObject(
            "cylinder",
            Cylinder(centre=(20.0 + jitter(15), 95.0 + jitter(10), cylinder_half), radius=34.0 + jitter(5),
                     half_height=cylinder_half),
            _material(rng, palette[4]),
        )
    )
    rod_half = 95.0 + jitter(10)
    objects.append(
        SceneObject(
            "thin_rod",
            Cylinder(centre=(-45.0 + jitter(10), -55.0 + jitter(10), rod_half), radius=1.6, half_height=rod_half),
            _material(rng, palette[5], base_cell=12.0, octaves=5),
            role="thin",
        )
    )
    lighting = Lighting(position=(-350.0 + jitter(80), -550.0 + jitter(80), 900.0 + jitter(80)))
    return SceneModel(objects=objects, lighting=lighting)


def _look_at(centre: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``R, t`` of a camera at ``centre`` looking at ``target``, world ``z`` up."""
    forward = target - centre
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    return R, -R @ centre


def camera_rig(views: int, size: tuple[int, int], seed: int, options: RigOptions | None = None) -> list[Camera]:
    """``views`` cameras at ``size`` (W, H) on arcs around the target (deterministic for ``seed``)."""
    options = options or RigOptions()
    rng = np.random.default_rng([seed, 2])
    width, height = size
    focal = options.focal_widths * width
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    target = np.asarray(TARGET, dtype=np.float64)
    cameras = []
    rows = -(-views // MAX_VIEWS_PER_ROW)
    for row in range(rows):
        in_row = min(MAX_VIEWS_PER_ROW, views - row * MAX_VIEWS_PER_ROW)
        for k in range(in_row):
            azimuth = (k - (in_row - 1) / 2.0) * options.azimuth_step_deg
            # A small zig-zag in elevation keeps the rig from being degenerate (all on one circle).
            elevation = options.elevation_deg + row * options.row_step_deg + (2.0 if k % 2 else -2.0)
            azimuth += rng.uniform(-options.jitter_deg, options.jitter_deg)
            elevation += rng.uniform(-options.jitter_deg, options.jitter_deg)
            a, e = np.deg2rad(azimuth), np.deg2rad(elevation)
            offset = np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
            R, t = _look_at(target + options.distance * offset, target)
            cameras.append(Camera(K, R, t, width, height))
    return cameras
