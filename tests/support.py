"""Paths shared by the test modules."""

from __future__ import annotations

from pathlib import Path

#: The repository's root folder and ``../shared`` beside it (real data, released weights, references).
ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
