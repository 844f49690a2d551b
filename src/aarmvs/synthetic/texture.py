"""Seeded, band-limited solid textures: multi-octave value noise evaluated at 3-D surface points.

Solid (3-D) noise needs no surface parametrisation, so spheres, boxes and cylinders are textured
without seams or poles, and a surface point has the same colour in every view (Lambertian scenes
are photo-consistent). Each octave samples a random lattice (periodic, ``table_size`` cells a side)
with trilinear interpolation, after its own random rotation and offset, so the sum does not repeat
visibly. Octaves finer than the pixel footprint are faded out (an analytic low-pass filter), which
together with the renderer's supersampling keeps the images free of texture aliasing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3-D rotation (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


#: Standard deviation of one octave: uniform values (1/sqrt(12)) after trilinear interpolation
#: (variance factor (2/3)**3).
_OCTAVE_STD = (1.0 / 12.0 * (2.0 / 3.0) ** 3) ** 0.5


class SolidNoise:
    """Value noise with ``channels`` independent channels, as a band-limited fractal sum."""

    def __init__(self, seed: int, channels: int = 4, table_size: int = 48, max_octaves: int = 8) -> None:
        rng = np.random.default_rng(seed)
        lattice = rng.random((channels, table_size, table_size, table_size), dtype=np.float32)
        # Pad by one cell (periodic copy) so trilinear sampling of [0, N] wraps exactly.
        padded = np.pad(lattice, ((0, 0), (0, 1), (0, 1), (0, 1)), mode="wrap")
        import torch  # here, not at the top: ``synth`` refuses a bad output folder without torch's start-up

        self.table = torch.from_numpy(padded)[None]  # (1, C, N+1, N+1, N+1)
        self.table_size = table_size
        self.channels = channels
        self.rotations = [_random_rotation(rng) for _ in range(max_octaves)]
        self.offsets = [rng.random(3) * table_size for _ in range(max_octaves)]

    def fractal(
        self, points: np.ndarray, base_cell: float, octaves: int, footprint: np.ndarray, gains: tuple[float, ...]
    ) -> np.ndarray:
        """Fractal sums at world-unit ``points`` ``(N, 3)``: ``(N, C)``, zero mean, about unit variance.

        Octave ``k`` has cells of ``base_cell / 2**k``; channel ``c`` weights it by ``gains[c]**k``
        (a larger gain keeps more fine detail). An octave's weight also falls linearly from 1 to 0
        as its cell shrinks from two to one ``footprint`` (the sample spacing on the surface, in
        world units, per point). All octaves are sampled in one ``grid_sample`` call.
        """
        if octaves > len(self.rotations):
            raise ValueError(f"at most {len(self.rotations)} octaves, got {octaves}")
        if len(gains) != self.channels:
            raise ValueError(f"need one gain per channel ({self.channels}), got {len(gains)}")
        cells = base_cell / 2.0 ** np.arange(octaves)
        # Octaves finer than every point's footprint have zero weight: skip them.
        octaves = max(1, int(np.count_nonzero(cells > float(np.min(footprint))))) if len(points) else 1
        cells = cells[:octaves]
        amplitudes = np.asarray(gains, dtype=np.float64)[:, None] ** np.arange(octaves)  # (C, K)
        # Per octave: lattice coordinates = rotation / cell applied to the point, plus an offset.
        # (numpy, not torch, for the elementwise work: torch's thread pool stalls on a busy machine.)
        transforms = np.stack([self.rotations[k].T / cells[k] for k in range(octaves)]).astype(np.float32)
        offsets = np.stack(self.offsets[:octaves]).astype(np.float32)
        local = np.asarray(points, dtype=np.float32)
        lattice = offsets[:, None, :] + local[None, :, 0:1] * transforms[:, None, 0, :]  # (K, N, 3)
        lattice += local[None, :, 1:2] * transforms[:, None, 1, :]
        lattice += local[None, :, 2:3] * transforms[:, None, 2, :]
        lattice = np.mod(lattice, np.float32(self.table_size))
        lattice *= np.float32(2.0 / self.table_size)
        lattice -= np.float32(1.0)
        import torch
        import torch.nn.functional as F

        # grid_sample's (x, y, z) index (W, H, D); align_corners=True maps -1..1 onto 0..N.
        values = F.grid_sample(
            self.table, torch.from_numpy(lattice)[None, None], mode="bilinear", padding_mode="border",
            align_corners=True,
        )[0, :, 0].numpy()  # (C, K, N)
        weights = np.clip(cells[:, None].astype(np.float32) / np.asarray(footprint, np.float32)[None] - 1.0, 0.0, 1.0)
        # Normalise so the full sum has unit variance (one octave has variance ~_OCTAVE_STD**2).
        scale = amplitudes / (np.sqrt((amplitudes**2).sum(axis=1, keepdims=True)) * _OCTAVE_STD)
        values -= np.float32(0.5)
        values *= weights[None] * scale.astype(np.float32)[:, :, None]
        return values.sum(axis=1).T


@dataclass(frozen=True)
class Material:
    """A procedural Lambertian albedo: two colours mixed by noise, chroma variation and fine detail.

    ``pattern`` is ``"noise"`` (blotches at all scales) or ``"marble"`` (noise-warped stripes).
    ``contrast`` scales the colour mix, ``chroma`` the hue variation and ``detail`` the fine,
    flat-spectrum brightness texture (use small values for an almost uniform, low-texture surface).
    """

    colour_a: tuple[float, float, float]
    colour_b: tuple[float, float, float]
    base_cell: float = 40.0
    octaves: int = 8
    contrast: float = 1.0
    chroma: float = 0.15
    detail: float = 1.0
    pattern: str = "noise"
    noise_seed: int = 0

    def to_json(self) -> dict:
        """A JSON-ready description."""
        return {name: (list(value) if isinstance(value, tuple) else value) for name, value in vars(self).items()}


# Per channel: colour mix, two chroma channels, fine detail (flat spectrum).
_CHANNEL_GAINS = (0.65, 0.6, 0.6, 0.95)
# Hue directions for the two chroma channels (roughly opponent colours, zero-sum).
_CHROMA_BASIS = np.array([[1.0, -0.5, -0.5], [0.0, 0.87, -0.87]], dtype=np.float32)


def albedo(material: Material, noise: SolidNoise, points: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Linear RGB albedo in ``[0, 1]`` at local surface points ``(N, 3)`` -> ``(N, 3)``."""
    values = noise.fractal(points, material.base_cell, material.octaves, footprint, _CHANNEL_GAINS)
    if material.pattern == "marble":
        phase = points[:, 0].astype(np.float32) * (2 * np.pi / material.base_cell) + 2.5 * values[:, 0]
        mix = 0.5 + 0.5 * material.contrast * np.sin(phase)
    else:
        mix = 0.5 + 0.5 * material.contrast * np.tanh(0.9 * values[:, 0])
    colour_a = np.asarray(material.colour_a, dtype=np.float32)
    colour_b = np.asarray(material.colour_b, dtype=np.float32)
    rgb = colour_a + (colour_b - colour_a) * mix[:, None]
    rgb += (0.3 * material.chroma) * (values[:, 1:3] @ _CHROMA_BASIS)
    rgb *= 1.0 + (0.18 * material.detail) * np.tanh(values[:, 3:4])
    return np.clip(rgb, 0.0, 1.0)
