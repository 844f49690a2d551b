"""Surfaces from fused clouds (``aarmvs mesh``)."""
