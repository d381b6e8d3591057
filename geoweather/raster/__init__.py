"""Gaussian projection and rasterization (scene splats and weather particles alike)."""
