"""Names of the camera conventions, apart from the camera maths so that option modules stay light."""

from typing import Literal

ResizeConvention = Literal["exact", "mvsnet"]
"""How intrinsics follow an image resize by ``s``: ``mvsnet`` scales fx, fy, cx, cy by ``s`` (the
authors, and what the released weights expect); ``exact`` maps pixel centres, ``u -> s(u+0.5)-0.5``."""
