"""The media room's numpy twins: each fused kernel's plain definition, which the tests compare it
with (gsplat's `_torch_impl` habit). Nothing in the render path calls these.

| twin | the fast path it defines |
|---|---|
| `fog_attenuate` | `FogMedium.attenuate` (a homogeneous layer: `physics.media.layer_blend`, fused) |
"""
from __future__ import annotations

import numpy as np

from ...physics.media import fog_blend
from .fog import FogMedium


def fog_attenuate(medium: FogMedium, radiance: np.ndarray, origins: np.ndarray, dirs: np.ndarray,
                  dist: np.ndarray) -> np.ndarray:
    """`FogMedium.attenuate` in numpy (`fog_blend` of `optical_depth`): its definition."""
    if medium.sigma == 0.0:
        return radiance
    return fog_blend(radiance, medium.optical_depth(origins, dirs, dist), medium.color)
