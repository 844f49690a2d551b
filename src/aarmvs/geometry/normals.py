"""Per-pixel normals of a depth map: the cross product of neighbouring back-projected points.

For a pixel ``p`` with camera-frame point ``P(p)``, the horizontal tangent is ``P(right) - P(left)``
when both neighbours are usable, else the one-sided difference to the usable one; the vertical tangent
likewise. A neighbour is usable when it is in the mask and its depth step is one a surface tilted at
most ``max_tilt_degrees`` away from facing the camera could give (``|dz| <= tan(tilt) * z / f``, f the
focal length in pixels along that axis), so tangents never span a depth discontinuity. The normal is the normalised
cross product of the two tangents, flipped to face the camera (``n . P < 0``). A pixel without a usable
neighbour in either direction, or with parallel tangents, gets the unit vector from the point to the
camera centre.
"""

from __future__ import annotations

import math

import torch

from aarmvs.geometry.conventions import DEFAULT_MAX_TILT_DEGREES


def _pad_along(tensor: torch.Tensor, dim: int, before: int, after: int) -> torch.Tensor:
    """Zero-pads dimension ``dim`` (counted from the end: -1 columns, -2 rows)."""
    pads = [0, 0] * (-1 - dim) + [before, after]
    return torch.nn.functional.pad(tensor, pads)


def _tangent(points: torch.Tensor, usable: torch.Tensor, dim: int, max_step: float) -> torch.Tensor:
    """``(3, H, W)`` tangent along image axis ``dim`` (-1: columns, -2: rows); zeros where there is none.

    Neighbours are linked when their depth step is at most ``max_step`` times the smaller depth.
    """
    length = points.shape[dim]
    step = points.narrow(dim, 1, length - 1) - points.narrow(dim, 0, length - 1)  # P[x+1] - P[x]
    depth = points[2]
    near = step[2].abs() <= max_step * torch.minimum(depth.narrow(dim, 1, length - 1), depth.narrow(dim, 0, length - 1))
    linked = (usable.narrow(dim, 1, length - 1) & usable.narrow(dim, 0, length - 1) & near).to(points.dtype)
    # Forward step where linked ahead plus backward step where linked behind: the central difference
    # P[x+1] - P[x-1] with both, the one-sided difference with one, zero with none.
    ahead = _pad_along(step * linked, dim, 0, 1)
    behind = _pad_along(step * linked, dim, 1, 0)
    return ahead + behind


def depth_normals(
    points: torch.Tensor,
    mask: torch.Tensor,
    focal: tuple[float, float],
    max_tilt_degrees: float = DEFAULT_MAX_TILT_DEGREES,
) -> torch.Tensor:
    """Unit normals ``(3, H, W)`` in the camera frame of ``(3, H, W)`` camera-frame points (planes x, y, z).

    ``mask`` ``(H, W)`` marks the pixels whose points exist; ``focal`` is ``(fx, fy)`` in pixels (the
    steps a tilted surface gives scale with ``z / f``). Outside the mask the result is finite but
    meaningless.
    """
    usable = mask & torch.isfinite(points).all(0) & (points[2] > 0)
    safe = torch.where(usable, points, torch.zeros_like(points))
    slope = math.tan(math.radians(max_tilt_degrees))
    along_u = _tangent(safe, usable, -1, slope / abs(focal[0]))
    along_v = _tangent(safe, usable, -2, slope / abs(focal[1]))
    normals = torch.stack([
        along_u[1] * along_v[2] - along_u[2] * along_v[1],
        along_u[2] * along_v[0] - along_u[0] * along_v[2],
        along_u[0] * along_v[1] - along_u[1] * along_v[0],
    ])
    length = normals.square().sum(0).sqrt_()

    distance = safe.square().sum(0).sqrt_()
    degenerate = length <= 1e-12 * distance.square()  # no tangent in some direction (or parallel ones)
    towards_camera = torch.where(distance > 0, -safe / distance.clamp_min(1e-30), _backwards(safe))
    normals = torch.where(degenerate, towards_camera, normals / length.clamp_min(1e-30))
    facing_away = (normals * safe).sum(0) > 0
    return torch.where(facing_away, -normals, normals)


def _backwards(points: torch.Tensor) -> torch.Tensor:
    """The unit vector towards the camera along the optical axis, in the shape of ``points``."""
    axis = torch.zeros_like(points)
    axis[2] = -1.0
    return axis
