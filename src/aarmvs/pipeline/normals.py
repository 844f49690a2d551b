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

DEFAULT_MAX_TILT_DEGREES = 85.0


def _pad_along(tensor: torch.Tensor, dim: int, before: int, after: int) -> torch.Tensor:
    """Zero-pads image axis ``dim`` (0: rows, 1: columns) of an ``(H, W)`` or ``(H, W, 3)`` tensor."""
    pads = [0, 0] * (tensor.ndim - 1 - dim) + [before, after]
    return torch.nn.functional.pad(tensor, pads)


def _tangent(points: torch.Tensor, usable: torch.Tensor, dim: int, max_step: float) -> torch.Tensor:
    """``(H, W, 3)`` tangent along image axis ``dim`` (0: rows, 1: columns); zeros where there is none.

    Neighbours are linked when their depth step is at most ``max_step`` times the smaller depth.
    """
    length = points.shape[dim]
    depth = points[..., 2]
    step = points.narrow(dim, 1, length - 1) - points.narrow(dim, 0, length - 1)  # P[x+1] - P[x]
    near = step[..., 2].abs() <= max_step * torch.minimum(
        depth.narrow(dim, 1, length - 1), depth.narrow(dim, 0, length - 1)
    )
    linked = usable.narrow(dim, 1, length - 1) & usable.narrow(dim, 0, length - 1) & near  # pair (x, x+1)

    ahead, ahead_ok = _pad_along(step, dim, 0, 1), _pad_along(linked, dim, 0, 1)  # at x: P[x+1] - P[x]
    behind, behind_ok = _pad_along(step, dim, 1, 0), _pad_along(linked, dim, 1, 0)  # at x: P[x] - P[x-1]
    one_sided = torch.where(
        ahead_ok.unsqueeze(-1), ahead, torch.where(behind_ok.unsqueeze(-1), behind, torch.zeros_like(ahead))
    )
    return torch.where((ahead_ok & behind_ok).unsqueeze(-1), ahead + behind, one_sided)


def depth_normals(
    points: torch.Tensor,
    mask: torch.Tensor,
    focal: tuple[float, float],
    max_tilt_degrees: float = DEFAULT_MAX_TILT_DEGREES,
) -> torch.Tensor:
    """Unit normals ``(H, W, 3)`` in the camera frame of ``(H, W, 3)`` camera-frame points.

    ``focal`` is ``(fx, fy)`` in pixels (the steps a tilted surface gives scale with ``z / f``).
    ``mask`` ``(H, W)`` marks the pixels whose points exist; outside it the result is meaningless
    (but finite).
    """
    depth = points[..., 2]
    usable = mask & torch.isfinite(points).all(-1) & (depth > 0)
    safe_points = torch.where(usable.unsqueeze(-1), points, torch.zeros_like(points))
    slope = math.tan(math.radians(max_tilt_degrees))
    along_u = _tangent(safe_points, usable, 1, slope / abs(focal[0]))
    along_v = _tangent(safe_points, usable, 0, slope / abs(focal[1]))
    normals = torch.linalg.cross(along_u, along_v, dim=-1)
    length = torch.linalg.vector_norm(normals, dim=-1, keepdim=True)

    towards_camera = -safe_points
    view_length = torch.linalg.vector_norm(towards_camera, dim=-1, keepdim=True)
    fallback = torch.where(
        view_length > 0, towards_camera / view_length.clamp_min(1e-30), points.new_tensor([0.0, 0.0, -1.0])
    )
    degenerate = length <= 1e-12 * view_length.square()
    normals = torch.where(degenerate, fallback, normals / length.clamp_min(1e-30))
    facing = (normals * towards_camera).sum(-1, keepdim=True) < 0
    return torch.where(facing, -normals, normals)
