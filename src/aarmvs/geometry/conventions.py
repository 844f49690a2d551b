"""Names and constants of the geometric conventions, apart from the maths so that option modules stay light."""

from typing import Literal

ResizeConvention = Literal["exact", "mvsnet"]
"""How intrinsics follow an image resize by ``s``: ``mvsnet`` scales fx, fy, cx, cy by ``s`` (the
authors, and what the released weights expect); ``exact`` maps pixel centres, ``u -> s(u+0.5)-0.5``."""

DEFAULT_MAX_TILT_DEGREES = 85.0
"""Degrees: a neighbour's depth step steeper than a surface this far from facing the camera is a
discontinuity that normals do not span (:func:`aarmvs.geometry.normals.depth_normals`,
``reconstruct --normal-max-tilt``)."""
