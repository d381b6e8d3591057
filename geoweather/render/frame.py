"""Typed frame results: the finished `Frame` (and, re-exported from `contracts`, the per-ray
`FrameBuffers` a frame is built in)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..contracts import FrameBuffers

__all__ = ["Frame", "FrameBuffers"]


@dataclass(frozen=True)
class Frame:
    """One rendered frame.

    rgb: (H, W, 3) float32 linear; depth: (H, W) float32 distance along the ray in metres, inf
    where the ray escapes to the sky; labels: (H, W) uint8 class ids (`gw.LABELS`); masks: name
    -> (H, W) float32 coverage in [0, 1]; timings: stage -> seconds.
    """

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    masks: dict[str, np.ndarray] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    index: int = 0
    t: float = 0.0
