"""One way for every secondary ray to leave a surface (pbrt's OffsetRayOrigin, simplified)."""
from __future__ import annotations

import numpy as np

from ..conventions import RAY_OFFSET_FACTOR


def spawn_ray(points: np.ndarray, normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Origins for rays leaving surface `points` in `dirs`, offset past the surface.

    points: (N, 3) float32 hit points; normals: (N, 3) unit geometric normals (either side);
    dirs: (N, 3) unit directions of the new rays. The offset is along the normal, flipped to the
    side the new ray leaves to, and scales with the magnitude of the coordinates so it stays
    above float32 rounding of the hit point: a spawned ray never re-hits its own triangle.
    -> (N, 3) float32 origins.
    """
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
    dirs = np.broadcast_to(np.asarray(dirs, dtype=np.float32), points.shape)
    a = np.abs(points)
    scale = np.maximum(np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2]), 1.0) * np.float32(RAY_OFFSET_FACTOR)
    # Leave on the side the new ray goes to; a ray exactly tangent (dot 0) is pushed along +normal.
    side = np.where(np.einsum("ij,ij->i", normals, dirs) < 0, np.float32(-1), np.float32(1))
    return points + normals * (side * scale)[:, None]
