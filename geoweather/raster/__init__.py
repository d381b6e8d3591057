"""Gaussian projection and tile rasterization, below both the scenes that are splats and the
weathers whose particles are Gaussians (`gaussians`)."""
