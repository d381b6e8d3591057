"""The project's conventions, in one place; nothing else redefines them.

World: right-handed, +Z up, metres; gravity is -Z unless a scene says otherwise.
Cameras: pinhole, camera-to-world 4x4, OpenCV axes (x right, y down, z forward), pixel centres
at +0.5. Colour: linear RGB float32 in [0, 1] inside; sRGB only at image I/O.
"""
from __future__ import annotations

import numpy as np

# --- world ---------------------------------------------------------------------------------
WORLD_UP = np.array([0.0, 0.0, 1.0], dtype=np.float32)
"""+Z up, metres."""

# --- precision boundaries -----------------------------------------------------------------
# Embree operates on float32 values; every array handed to a RayCaster is float32.
EMBREE_DTYPE = np.float32
# Secondary rays leave a surface offset along the normal by this factor times the hit's scale
# (max |coordinate|, at least 1 m), which steps past the hit triangle above float32 ULP
# (2^-23 ~ 1.2e-7 relative; 64 ULP of headroom covers Embree's own intersection error).
RAY_OFFSET_FACTOR = 64 * 2.0**-23
# A direction component below this is treated as parallel to an axis-aligned plane.
PARALLEL_EPS = 1e-9

# --- cameras ----------------------------------------------------------------------------------
# OpenCV camera axes: x right, y down, z forward. OpenGL / nerfstudio: x right, y up, z backward.
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiply a camera-to-world matrix by this to switch between OpenCV and OpenGL axes."""
PIXEL_CENTER = 0.5

PARTICLE_NEAR_M = 0.2
"""Particles (Gaussians) nearer than this to the camera, along its axis, are not drawn: the EWA
projection's linearisation blows up at the camera (3DGS uses 0.2 as well)."""

# --- semantic classes -------------------------------------------------------------------------
LABELS: dict[str, int] = {
    "sky": 0,
    "road": 1,
    "sidewalk": 2,
    "building": 3,
    "roof": 4,
    "vegetation": 5,
    "car": 6,
    "pole": 7,
    "terrain": 8,
    "water": 9,
    "snow": 10,
    "background": 11,
}
"""Semantic class ids of `Frame.labels`; weathers add water and snow. "background" is what a
reconstructed scene shows past its mesh (a field run's outer shell: the capture's far wall or
landscape, at a finite depth, appearance only): not sky (it is there, at that distance) and not
a surface of the scene (no ray question sees it). Always the last id."""
FIELD_CLASSES = LABELS["background"]
"""Classes a trained field's semantic head predicts (ids 0 .. FIELD_CLASSES - 1): every label but
"background", which is never a training label (a frame's pixels past the mesh)."""
LABEL_NAMES: tuple[str, ...] = tuple(sorted(LABELS, key=LABELS.get))
GROUND_LABELS = ("road", "sidewalk", "terrain")
"""Classes that make up the ground a flood plane is fitted to."""

# A colour per class for label previews (sRGB uint8).
LABEL_COLORS = np.array(
    [
        [70, 130, 180],  # sky
        [128, 64, 128],  # road
        [244, 35, 232],  # sidewalk
        [70, 70, 70],  # building
        [190, 153, 153],  # roof
        [107, 142, 35],  # vegetation
        [0, 0, 142],  # car
        [153, 153, 153],  # pole
        [152, 251, 152],  # terrain
        [0, 80, 255],  # water
        [255, 255, 255],  # snow
        [120, 110, 90],  # background
    ],
    dtype=np.uint8,
)


# --- colour -----------------------------------------------------------------------------------
def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] -> linear RGB (IEC 61966-2-1). c: (..., 3) float."""
    c = np.asarray(c, dtype=np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear RGB -> sRGB in [0, 1], clipped. c: (..., 3) float."""
    c = np.clip(np.asarray(c, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1.0 / 2.4) - 0.055).astype(
        np.float32
    )


_LUT_SIZE = 4096
# Linear -> sRGB uint8 through a table: within one code value of the exact power law (checked
# in tests), and ~10x faster per pixel.
_SRGB_LUT = (linear_to_srgb(np.linspace(0, 1, _LUT_SIZE, dtype=np.float32)) * 255.0 + 0.5).astype(np.uint8)


def to_uint8_srgb(rgb_linear: np.ndarray) -> np.ndarray:
    """Linear float image (H, W, 3) -> sRGB uint8 (H, W, 3); NaN maps to 0."""
    x = np.nan_to_num(np.asarray(rgb_linear, dtype=np.float32), nan=0.0)
    idx = (np.clip(x, 0.0, 1.0) * (_LUT_SIZE - 1) + 0.5).astype(np.int32)
    return _SRGB_LUT[idx]
