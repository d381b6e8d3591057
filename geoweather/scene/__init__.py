"""Scenes and their sources (synthetic, mesh, radiance field, Gaussians)."""
from .appearance import MeshAppearance, TexturedAppearance, facing, lambert
from .scene import Scene, orbit_cameras
from .sky import Sky, Sun

__all__ = ["MeshAppearance", "TexturedAppearance", "Scene", "Sky", "Sun", "facing", "lambert", "orbit_cameras"]
