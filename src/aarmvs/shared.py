"""The ``shared`` folder beside the repository: real data, the released weights, reference outputs."""

from __future__ import annotations

from pathlib import Path

#: The checkout's root folder (``src/aarmvs/shared.py`` -> three levels up).
REPOSITORY = Path(__file__).resolve().parents[2]


def shared_candidates(*parts: str) -> list[Path]:
    """``shared/<parts>`` beside the repository, then beside the working directory (without repeats)."""
    candidates = [REPOSITORY.parent / "shared" / Path(*parts), Path.cwd().parent / "shared" / Path(*parts)]
    return list(dict.fromkeys(candidates))


def shared_folder(*parts: str) -> Path:
    """The first of :func:`shared_candidates` that exists (else the first, for messages)."""
    candidates = shared_candidates(*parts)
    return next((folder for folder in candidates if folder.exists()), candidates[0])
