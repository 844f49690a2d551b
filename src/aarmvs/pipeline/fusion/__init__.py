"""Fusion stage: photometric and geometric filtering of the depth maps, normals, fusion into one point cloud."""
