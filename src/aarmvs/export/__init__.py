"""Handing a reconstruction to other tools (``aarmvs export``)."""
