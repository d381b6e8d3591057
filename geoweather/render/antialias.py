"""The compositor's anti-aliasing stage: the pixels the layers ask for, re-rendered at k x k.

Each interface may return an `AARequest` (its per-pixel need for more samples and a budget);
this stage picks each request's highest-scoring pixels, traces a regular k x k grid of sub-pixel
rays through them and runs the frame's own stages on those rays once for all layers (scene hit,
shading, every layer's interface, the camera segment's media), and averages the sub-samples into
the pixel. The sub-samples are laid out as an image of k rows by M k columns (`SubSamples`), one
k x k tile per pixel, so an interface that works on 2 x 2 blocks of neighbouring rays finds
them inside a tile (k even) as it finds them in the frame.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..contracts import AARequest


def select_pixels(score: np.ndarray, budget: int, *, min_score: float = 0.0) -> np.ndarray:
    """Flat indices (sorted) of up to `budget` pixels with the highest score above min_score."""
    flat = score.reshape(-1)
    cand = np.flatnonzero(flat > min_score)
    if budget <= 0:
        return cand[:0]
    if len(cand) <= budget:
        return cand
    top = np.argpartition(flat[cand], len(cand) - budget)[len(cand) - budget:]
    return np.sort(cand[top])


def subpixel_offsets(k: int) -> np.ndarray:
    """A regular k x k grid of sample positions inside a unit pixel, (k*k, 2) (x, y) in (0, 1),
    row-major (sample r k + c at row r, column c)."""
    u = (np.arange(k) + 0.5) / k
    x, y = np.meshgrid(u, u)
    return np.stack([x.ravel(), y.ravel()], 1)


def requested_pixels(requests: Sequence[AARequest]) -> tuple[np.ndarray, int]:
    """The union of every request's pixels (sorted flat ids) and the k they are sampled at (the
    largest asked for: a pixel two layers ask for gets the finer grid). -> (ids (M,), k)."""
    picked = [(select_pixels(r.score, int(r.budget), min_score=r.min_score), int(r.k))
              for r in requests if r.k > 1 and r.budget > 0]
    picked = [(ids, k) for ids, k in picked if len(ids)]  # a request that picked nothing sets no k
    if not picked:
        return np.zeros(0, np.int64), 1
    k = max(k for _, k in picked)
    asked = [ids for ids, _ in picked]
    return (asked[0] if len(asked) == 1 else np.unique(np.concatenate(asked))), k


def to_tiles(x: np.ndarray, m: int, k: int) -> np.ndarray:
    """Per-sub-sample values in pixel-major order (M k k, ...) (pixel p's sample r k + c) -> the
    `SubSamples` image order (k, M, k): row r, pixel p, column c. An exact permutation."""
    tail = x.shape[1:]
    return np.ascontiguousarray(x.reshape((m, k, k) + tail).swapaxes(0, 1)).reshape((m * k * k,) + tail)


def from_tiles(x: np.ndarray, m: int, k: int) -> np.ndarray:
    """`to_tiles` undone: (k M k, ...) image order -> (M, k k, ...) each pixel's samples, row-major."""
    tail = x.shape[1:]
    return np.ascontiguousarray(x.reshape((k, m, k) + tail).swapaxes(0, 1)).reshape((m, k * k) + tail)
