"""Where network weights are: the authors' released checkpoints (names, checksums), the folders searched
for them, and the file behind a ``--weights`` value. Reads no weights and loads no torch, so that a
command refuses a wrong ``--weights`` at once (:mod:`aarmvs.model.weights` loads them)."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from aarmvs.errors import AarmvsError, file_error
from aarmvs.shared import shared_candidates

DEFAULT_BASE_URL = "https://github.com/QT-Zhu/AA-RMVSNet/raw/main/checkpoints/"
BASE_URL_ENV = "AARMVS_WEIGHTS_URL"
CACHE_ENV = "AARMVS_CACHE"


@dataclass(frozen=True)
class ReleasedWeights:
    """One of the authors' checkpoints."""

    name: str
    filename: str
    sha256: str


RELEASED = {
    "dtu": ReleasedWeights("dtu", "model_dtu_v2.ckpt", "4232dd8e405f9eb73bb869fb9cd4668a25454c5221e2a5b6a3b155de5853c8fc"),
    "blended": ReleasedWeights(
        "blended", "model_blended_v2.ckpt", "650340b20396f1e6fe3196bad23e3d32800eb864a037d76cc5b1f9415a86b2f9"
    ),
}


# Locations -----------------------------------------------------------------------------------------
def cache_dir() -> Path:
    """Where downloaded weights live: ``$AARMVS_CACHE/weights`` or ``~/.cache/aarmvs/weights``."""
    root = os.environ.get(CACHE_ENV)
    return Path(root) / "weights" if root else Path.home() / ".cache" / "aarmvs" / "weights"


def search_dirs() -> list[Path]:
    """Folders searched for released weights, in order."""
    return list(dict.fromkeys([cache_dir(), *shared_candidates("weights")]))


def missing_weights_message(name: str, folders: list[Path] | None = None) -> str:
    """What to do when ``name`` is in none of ``folders`` (default: :func:`search_dirs`)."""
    release = RELEASED[name]
    searched = ", ".join(str(folder) for folder in (search_dirs() if folders is None else folders))
    return (
        f"released weights '{name}' ({release.filename}) not found (searched {searched}); get them with "
        f"`aarmvs weights download {name}` (from {DEFAULT_BASE_URL}{release.filename}) or pass a .ckpt/.safetensors path"
    )


def find_released(name: str, folders: list[Path] | None = None) -> Path:
    """Path of the released checkpoint ``name`` ("dtu" or "blended") in the first of ``folders`` (default:
    :func:`search_dirs`) that holds it; :class:`AarmvsError` if absent."""
    if name not in RELEASED:
        raise AarmvsError(f"unknown released weights {name!r}; choose one of {', '.join(RELEASED)}")
    folders = search_dirs() if folders is None else folders
    for folder in folders:
        candidate = folder / RELEASED[name].filename
        if candidate.is_file():
            return candidate
    raise AarmvsError(missing_weights_message(name, folders))


def sha256_file(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def weights_file(spec: str | Path, folders: list[Path] | None = None) -> Path:
    """The file behind ``spec``: a released name (looked up in ``folders``, default :func:`search_dirs`), a
    weights file, or a checkpoint folder's model.safetensors."""
    spec_text = str(spec)
    if spec_text in RELEASED:
        return find_released(spec_text, folders)
    path = Path(spec_text)
    if path.is_dir():
        if not (path / "model.safetensors").is_file():
            raise file_error(path, "a folder, but not a training checkpoint (no model.safetensors in it)")
        return path / "model.safetensors"
    if not path.is_file():
        raise file_error(path, f"no such weights file (or use one of: {', '.join(RELEASED)})")
    return path
