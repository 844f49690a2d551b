"""The moment a run first writes to its output folder: it is marked as the tool's own and the run's log opens.

Every check of a command comes before :func:`claim_output`; a run that fails before it leaves its output
folder byte for byte as it was (a new folder is removed again by :func:`aarmvs.io.lock.output_lock`).
"""

from __future__ import annotations

from pathlib import Path

from aarmvs.io.manifest import write_manifest
from aarmvs.progress import open_log_files


def claim_output(folder: Path, kind: str) -> None:
    """Writes ``folder``'s manifest (``kind`` output) if it has none and opens the run's deferred log files."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    write_manifest(folder, kind)
    open_log_files()
