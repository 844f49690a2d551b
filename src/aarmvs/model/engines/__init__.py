"""Inference engines: two implementations of the depth sweep, one interface, tested equal.

- ``reference`` (:mod:`.reference`): module by module; training, float64 and ``engine="reference"``.
- ``fused`` (:mod:`.fused`): pixel-major buffers, a gather warp that also subtracts the reference,
  fused in-place gates; the default without autograd in float32 or bfloat16.

Each engine is built from the network modules it runs (the reweighting net and the recurrent
regulariser, never the network itself) and gives a sweep object whose ``score(depth)`` runs the next
hypothesis and returns its score slice ``(B, H, W)``. The driver that picks an engine and streams the
slices lives in :mod:`aarmvs.model.inference`, with the settings it follows.
"""
