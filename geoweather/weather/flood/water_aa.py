"""Adaptive anti-aliasing for water: pick the pixels that need more samples, place the samples.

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


def _neighbour_max_abs_diff(x: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """max over the 4 neighbours of |x - x_nb| for (h, w) or (h, w, c) (max over c); with
    `valid` (h, w) bool, only pairs of two valid pixels count."""
    out = np.zeros(x.shape[:2], np.float32)
    for axis in (0, 1):
        diff = np.abs(np.diff(x, axis=axis))
        if diff.ndim == 3:
            diff = diff.max(axis=2)
        if valid is not None:
            both = valid[1:] & valid[:-1] if axis == 0 else valid[:, 1:] & valid[:, :-1]
            diff = np.where(both, diff, 0.0)
        if axis == 0:
            out[1:] = np.maximum(out[1:], diff)
            out[:-1] = np.maximum(out[:-1], diff)
        else:
            out[:, 1:] = np.maximum(out[:, 1:], diff)
            out[:, :-1] = np.maximum(out[:, :-1], diff)
    return out


def dilate4(mask: np.ndarray) -> np.ndarray:
    """A (h, w) bool mask grown by one pixel in the 4 directions."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def aa_scores(rgb: np.ndarray, water: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """`aa_scores_numpy` as a fused numba kernel (the same score; luminance only near water)."""
    from ._water_kernels import aa_scores as kernel

    out = np.empty(water.shape, np.float32)
    kernel(np.ascontiguousarray(rgb, np.float32), np.ascontiguousarray(water), np.ascontiguousarray(normals, np.float32),
           LUMINANCE, np.float32(NORMAL_GAIN), out)
    return out


def aa_scores_numpy(rgb: np.ndarray, water: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Need for more samples per pixel. rgb (h, w, 3) linear; water (h, w) bool (light passed
    through water); normals (h, w, 3) surface normals (0 off the surface; compared only between
    two surface pixels). -> (h, w) float32, 0 away from water."""
    lum = np.clip(rgb, 0.0, 1.0) @ LUMINANCE
    score = _neighbour_max_abs_diff(lum)
    on_surface = np.any(normals != 0, axis=2)
    score = np.maximum(score, NORMAL_GAIN * _neighbour_max_abs_diff(normals, on_surface))
    return np.where(dilate4(water), score, 0.0).astype(np.float32)
