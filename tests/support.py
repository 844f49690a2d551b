"""Paths shared by the test modules."""

from __future__ import annotations

from pathlib import Path

#: The repository's root folder and ``../shared`` beside it (real data, released weights, references).
ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


def open3d_or_skip():
    """Open3D, or a skip that says how to install it (its wheel fails with OSError without libusb-1.0)."""
    import pytest

    try:
        import open3d
    except (ImportError, OSError) as error:
        pytest.skip(f"needs Open3D: pip install 'aarmvs[mesh]' and apt-get install -y libusb-1.0-0 ({error})")
    return open3d
