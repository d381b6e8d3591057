"""Adaptive anti-aliasing for water: which pixels need more samples (their scores); the
compositor's anti-aliasing stage (`render.antialias`) picks them and places the samples.

ClimateNeRF renders the whole frame 4x larger; water aliases only at its edge and where wave
normals change faster than the pixel grid (sun glints, the reflected skyline breaking up). The
score of a pixel is its contrast with its 4 neighbours (clipped luminance, as the frame will be
displayed) and the change of the surface normal across them, over pixels on or next to water;
the highest-scoring pixels, up to a budget, get a regular k x k grid of sub-pixel rays: the
flood's interface returns these scores as an `AARequest`, and the compositor's anti-aliasing
stage (`render.antialias`) re-renders the pixels it picks through the whole frame.
"""
from __future__ import annotations

import numpy as np

LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)
"""Rec. 709 luminance weights of linear RGB."""
# A pixel whose contrast with its neighbours is below this (linear luminance, ~2 sRGB codes near
# mid-grey) gains nothing visible from more samples.
MIN_CONTRAST = 0.01
# A normal that turns by |dN| between neighbours turns the reflected ray by ~2|dN|, sweeping
# the reflection across the scene; half the typical radiance contrast of a street (~0.25 per
# radian swept x 2) converts that to a luminance-like score.
NORMAL_GAIN = 0.5


def aa_scores(rgb: np.ndarray, water: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """`_reference.aa_scores` as a fused numba kernel (the same score; luminance only on the rows
    within 2 of a row with water, the rows the scores read)."""
    from ._water_kernels import aa_scores as kernel

    out = np.empty(water.shape, np.float32)
    kernel(np.ascontiguousarray(rgb, np.float32), np.ascontiguousarray(water), np.ascontiguousarray(normals, np.float32),
           LUMINANCE, np.float32(NORMAL_GAIN), out)
    return out
