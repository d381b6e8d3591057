"""Synthetic scenes, camera paths and hard cases (numpy, trimesh and geoweather's leaves only)."""
from .hardcases import HARD_CASES, box_under_roof, empty, single_plane
from .meshbuild import LabelledMesh, MeshBuilder
from .paths import CAMERA_PATHS, PATHS, drive_camera_path, drive_path, orbit_camera_path, orbit_path
from .street import StreetSpec, build_street

__all__ = [
    "CAMERA_PATHS", "HARD_CASES", "PATHS", "LabelledMesh", "MeshBuilder", "StreetSpec",
    "box_under_roof", "build_street", "drive_camera_path", "drive_path", "empty", "orbit_camera_path", "orbit_path", "single_plane",
]
