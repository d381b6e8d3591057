"""Gaussian projection and tile rasterization, below both the scenes that are splats
(`splats`: 3DGS's forward pass, SH colour) and the weathers whose particles are Gaussians
(`gaussians`)."""
