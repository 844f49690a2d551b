"""The ``shared`` folder: real data, the released weights, reference outputs (none of it in the package).

Where it is, in this order: the folder named by the environment variable ``AARMVS_SHARED``; else, when
this package runs from a source checkout (``src/aarmvs`` under a folder with ``pyproject.toml``),
``shared/`` beside that checkout; else ``shared/`` beside the working directory. An installed wheel has no
checkout, so it finds the folder only through ``AARMVS_SHARED`` or the working directory.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Names the shared folder (it then is the only place looked at).
SHARED_ENV = "AARMVS_SHARED"


def checkout_root(package: Path = Path(__file__).resolve().parent) -> Path | None:
    """The source checkout this package runs from (``<root>/src/aarmvs``), or None when installed."""
    root = package.parent.parent
    if package.parent.name == "src" and (root / "pyproject.toml").is_file():
        return root
    return None


def shared_candidates(*parts: str) -> list[Path]:
    """Where ``shared/<parts>`` may be, in the order of the module docstring (without repeats)."""
    named = os.environ.get(SHARED_ENV, "")
    if named:
        return [Path(named).expanduser() / Path(*parts)]
    root = checkout_root()
    candidates = ([root.parent / "shared"] if root is not None else []) + [Path.cwd().parent / "shared"]
    return list(dict.fromkeys(candidate / Path(*parts) for candidate in candidates))


def shared_folder(*parts: str) -> Path:
    """The first of :func:`shared_candidates` that exists (else the first, for messages)."""
    candidates = shared_candidates(*parts)
    return next((folder for folder in candidates if folder.exists()), candidates[0])
