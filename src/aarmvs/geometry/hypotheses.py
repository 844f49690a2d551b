"""Depth hypotheses for the plane sweep: linear in depth, or linear in inverse depth.

All functions return a float64 numpy array of shape ``(D,)``, ascending in depth. The DTU test path
uses ``linear_hypotheses(depth_min, interval * interval_scale, D)``; scenes with a large depth range
(Tanks and Temples, BlendedMVS) are better served by ``inverse_depth_hypotheses``.
"""

from __future__ import annotations

import numpy as np

from aarmvs.errors import AarmvsError


def _check_count(num: int) -> int:
    if int(num) != num or num < 1:
        raise AarmvsError(f"the number of depth hypotheses must be a positive integer, got {num!r}")
    return int(num)


def _check_range(depth_min: float, depth_max: float) -> None:
    if not (np.isfinite(depth_min) and np.isfinite(depth_max)):
        raise AarmvsError(f"depth range must be finite, got [{depth_min}, {depth_max}]")
    if not 0 < depth_min < depth_max:
        raise AarmvsError(f"depth range needs 0 < depth_min < depth_max, got [{depth_min}, {depth_max}]")


def linear_hypotheses(depth_min: float, interval: float, num: int) -> np.ndarray:
    """``depth_min + k * interval`` for ``k = 0 .. num-1`` (the MVSNet cam-file convention)."""
    num = _check_count(num)
    if not (np.isfinite(depth_min) and depth_min > 0):
        raise AarmvsError(f"depth_min must be positive, got {depth_min}")
    if not (np.isfinite(interval) and interval > 0):
        raise AarmvsError(f"depth interval must be positive, got {interval}")
    return float(depth_min) + float(interval) * np.arange(num, dtype=np.float64)


def linear_hypotheses_between(depth_min: float, depth_max: float, num: int) -> np.ndarray:
    """``num`` depths evenly spaced from ``depth_min`` to ``depth_max`` (both included)."""
    num = _check_count(num)
    _check_range(depth_min, depth_max)
    if num == 1:
        return np.array([float(depth_min)])
    return np.linspace(float(depth_min), float(depth_max), num, dtype=np.float64)


def inverse_depth_hypotheses(depth_min: float, depth_max: float, num: int) -> np.ndarray:
    """``num`` depths evenly spaced in ``1/depth`` between ``depth_min`` and ``depth_max``, ascending."""
    num = _check_count(num)
    _check_range(depth_min, depth_max)
    if num == 1:
        return np.array([float(depth_min)])
    inverse = np.linspace(1.0 / float(depth_min), 1.0 / float(depth_max), num, dtype=np.float64)
    depths = 1.0 / inverse
    # Pin the ends exactly (1/(1/x) can be off by an ulp).
    depths[0], depths[-1] = float(depth_min), float(depth_max)
    return depths
