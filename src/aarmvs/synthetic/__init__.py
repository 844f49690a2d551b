"""Synthetic DTU-like scenes with exact ground truth.

``scene.generate_scene`` writes a scene in the MVSNet layout plus ``gt/``; ``layout`` holds the
objects and camera rig, ``render`` the ray caster, ``shapes`` the primitives and ``texture`` the
band-limited solid textures.
"""
