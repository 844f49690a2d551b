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
import torch
import torch.nn.functional as F


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3-D rotation (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


class SolidNoise:
    """Value noise with ``channels`` independent channels, as a band-limited fractal sum."""

    def __init__(self, seed: int, channels: int = 3, table_size: int = 48, max_octaves: int = 8) -> None:
        rng = np.random.default_rng(seed)
        lattice = rng.random((channels, table_size, table_size, table_size), dtype=np.float32)
        # Pad by one cell (periodic copy) so trilinear sampling of [0, N] wraps exactly.
        padded = np.pad(lattice, ((0, 0), (0, 1), (0, 1), (0, 1)), mode="wrap")
        self.table = torch.from_numpy(padded)[None]  # (1, C, N+1, N+1, N+1)
        self.table_size = table_size
        self.channels = channels
        self.rotations = [_random_rotation(rng) for _ in range(max_octaves)]
        self.offsets = [rng.random(3) * table_size for _ in range(max_octaves)]

    def fractal(
        self, points: np.ndarray, base_cell: float, octaves: int, footprint: np.ndarray, gain: float = 0.7
    ) -> np.ndarray:
        """Zero-mean fractal sum at world-unit ``points`` ``(N, 3)``: ``(N, C)``, roughly in [-0.5, 0.5].

        Octave ``k`` has cells of ``base_cell / 2**k`` and amplitude ``gain**k``; its weight falls
        linearly from 1 to 0 as its cell shrinks from two to one ``footprint`` (the sample spacing on
        the surface, in world units, per point). All octaves are sampled in one ``grid_sample`` call.
        """
        if octaves > len(self.rotations):
            raise ValueError(f"at most {len(self.rotations)} octaves, got {octaves}")
        cells = base_cell / 2.0 ** np.arange(octaves)
        # Octaves finer than every point's footprint have zero weight: skip them.
        octaves = max(1, int(np.count_nonzero(cells > float(np.min(footprint))))) if len(points) else 1
        cells = cells[:octaves]
        amplitudes = gain ** np.arange(octaves)
        # Per octave: lattice coordinates = rotation / cell applied to the point, plus an offset.
        transforms = torch.from_numpy(
            np.stack([self.rotations[k].T / cells[k] for k in range(octaves)]).astype(np.float32)
        )
        offsets = torch.from_numpy(np.stack(self.offsets[:octaves]).astype(np.float32))
        local = torch.from_numpy(np.asarray(points, dtype=np.float32))
        lattice = torch.matmul(local[None], transforms) + offsets[:, None, :]  # (K, N, 3)
        lattice = torch.remainder(lattice, float(self.table_size)).mul_(2.0 / self.table_size).sub_(1.0)
        # grid_sample's (x, y, z) index (W, H, D); align_corners=True maps -1..1 onto 0..N.
        values = F.grid_sample(
            self.table, lattice[None, None], mode="bilinear", padding_mode="border", align_corners=True
        )[0, :, 0]  # (C, K, N)
        footprint_t = torch.from_numpy(np.asarray(footprint, dtype=np.float32))
        cells_t = torch.from_numpy(cells.astype(np.float32))
        weights = torch.clamp(cells_t[:, None] / footprint_t[None, :] - 1.0, 0.0, 1.0)
        weights *= torch.from_numpy(amplitudes.astype(np.float32))[:, None]  # (K, N)
        total = torch.einsum("ckn,kn->nc", values - 0.5, weights) / float(amplitudes.sum())
        return total.numpy()


@dataclass(frozen=True)
class Material:
    """A procedural Lambertian albedo: two colours mixed by noise, plus chroma variation.

    ``pattern`` is ``"noise"`` (blotches at all scales) or ``"marble"`` (noise-warped stripes).
    ``contrast`` scales the mix (use ~0.02 for an almost uniform, low-texture surface).
    """

    colour_a: tuple[float, float, float]
    colour_b: tuple[float, float, float]
    base_cell: float = 40.0
    octaves: int = 7
    contrast: float = 1.0
    chroma: float = 0.15
    pattern: str = "noise"
    noise_seed: int = 0

    def to_json(self) -> dict:
        """A JSON-ready description."""
        return {
            "colour_a": list(self.colour_a),
            "colour_b": list(self.colour_b),
            "base_cell": self.base_cell,
            "octaves": self.octaves,
            "contrast": self.contrast,
            "chroma": self.chroma,
            "pattern": self.pattern,
            "noise_seed": self.noise_seed,
        }


# Hue directions for the two chroma channels (roughly opponent colours, zero-sum).
_CHROMA_BASIS = np.array([[1.0, -0.5, -0.5], [0.0, 0.87, -0.87]], dtype=np.float32)


def albedo(material: Material, noise: SolidNoise, points: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Linear RGB albedo in ``[0, 1]`` at local surface points ``(N, 3)`` -> ``(N, 3)``."""
    values = noise.fractal(points, material.base_cell, material.octaves, footprint)
    signal = values[:, 0] * 2.0  # ~[-1, 1]
    if material.pattern == "marble":
        stripes = np.sin(points[:, 0] * (2 * np.pi / material.base_cell) + 9.0 * signal)
        mix = 0.5 + 0.5 * material.contrast * stripes * (0.6 + 0.4 * np.abs(signal))
    else:
        mix = 0.5 + 0.5 * material.contrast * np.clip(1.6 * signal, -1.0, 1.0)
    colour_a = np.asarray(material.colour_a, dtype=np.float32)
    colour_b = np.asarray(material.colour_b, dtype=np.float32)
    rgb = colour_a + (colour_b - colour_a) * mix[:, None].astype(np.float32)
    rgb += material.chroma * 2.0 * (values[:, 1:3] @ _CHROMA_BASIS)
    return np.clip(rgb, 0.0, 1.0)
