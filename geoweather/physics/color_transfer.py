"""Colour-statistics transfer (Reinhard et al. 2001, "Color Transfer between Images") in l-alpha-beta.

ClimateNeRF stylises the scene toward a winter photo before adding snow (supp. Fig. 12: snow on
green leaves looks wrong). Reinhard's transfer is the colour-only core of that: in the
decorrelated l-alpha-beta space (Ruderman et al. 1998), shift and scale each channel so the
scene's mean and standard deviation become the style's:

    lab = M_lab log10(M_lms rgb),  lab' = (lab - mu_src) sigma_dst / sigma_src + mu_dst

`strength` blends lab and lab' linearly (0: unchanged, 1: full transfer). Geometry is never
touched; callers apply the transfer to albedo and scale the lit radiance by the ratio.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..jit import numba

# Linear RGB -> LMS cone space (Reinhard et al. 2001, Eq. 4, via XYZ).
M_LMS = np.array([[0.3811, 0.5783, 0.0402], [0.1967, 0.7244, 0.0782], [0.0241, 0.1288, 0.8444]])
# log LMS -> l alpha beta (Eq. 6): an achromatic and two opponent channels.
M_LAB = np.diag([1 / np.sqrt(3), 1 / np.sqrt(6), 1 / np.sqrt(2)]) @ np.array([[1, 1, 1], [1, 1, -2], [1, -1, 0]], float)
M_LMS_INV = np.linalg.inv(M_LMS)
M_LAB_INV = np.linalg.inv(M_LAB)
LMS_FLOOR = 1e-4  # log10 of black: clamp LMS so a zero colour maps to a finite l (-4)
STD_FLOOR = 1e-4  # a flat channel (sigma 0) is shifted, not scaled by 1/0


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) linear RGB -> (..., 3) l-alpha-beta (float64)."""
    lms = np.maximum(np.asarray(rgb, np.float64) @ M_LMS.T, LMS_FLOOR)
    return np.log10(lms) @ M_LAB.T


def lab_to_rgb(lab: np.ndarray) -> np.ndarray:
    """Inverse of `rgb_to_lab` (no clipping). (..., 3) -> (..., 3) float64."""
    return (10.0 ** (np.asarray(lab, np.float64) @ M_LAB_INV.T)) @ M_LMS_INV.T


@dataclass(frozen=True)
class LabStats:
    """Per-channel mean and standard deviation in l-alpha-beta."""

    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    @classmethod
    def of(cls, rgb: np.ndarray, weights: np.ndarray | None = None) -> "LabStats":
        """Statistics of colours (N, 3) (or an image (H, W, 3)), optionally weighted (N,)."""
        lab = rgb_to_lab(np.asarray(rgb).reshape(-1, 3))
        w = np.ones(len(lab)) if weights is None else np.asarray(weights, np.float64).reshape(-1)
        w = w / w.sum()
        mu = w @ lab
        sd = np.sqrt(w @ (lab - mu) ** 2)
        return cls(tuple(float(x) for x in mu), tuple(float(x) for x in sd))


def transfer(rgb: np.ndarray, src: LabStats, dst: LabStats, strength: float) -> np.ndarray:
    """Reinhard transfer of colours (..., 3) from statistics src toward dst, blended by strength
    in [0, 1]; -> (..., 3) float32 linear RGB, clipped to [0, 1]. One fused parallel pass over
    the colours (numba; the snow restyle calls it on every restyled hit of a frame): the same
    float64 arithmetic per colour as the numpy chain `transfer_reference`, bit-identical on this
    machine (tested exactly). Measured at 1 thread (/work/s13/splat/transab.py, 150k colours picked
    by a mask, 11 interleaved calls, load 4.7): 21 ms CPU a call vs the reference's 36 ms (1.7x);
    the 1M-splat all-four frame spends ~27 ms CPU a frame in it (cProfile: 82 ms over 43 calls
    in 3 frames, /work/s13/splat/prof.log). rgb whose last axis is not 3: ValueError."""
    if strength == 0.0:
        return np.asarray(rgb, np.float32)
    a = np.asarray(rgb)
    if a.shape[-1:] != (3,):
        raise ValueError(f"transfer: rgb must be (..., 3), got shape {a.shape}")
    shape = a.shape
    flat = np.ascontiguousarray(a.reshape(-1, 3), np.float64)
    mu_s, sd_s = np.asarray(src.mean, np.float64), np.maximum(np.asarray(src.std, np.float64), STD_FLOOR)
    mu_d, sd_d = np.asarray(dst.mean, np.float64), np.asarray(dst.std, np.float64)
    out = np.empty((len(flat), 3), np.float32)
    _transfer_kernel(flat, mu_s, sd_d / sd_s, mu_d, float(strength), out)
    return out.reshape(shape)


@numba.njit(parallel=True, cache=True, fastmath=False)
def _transfer_kernel(rgb, mu_s, gain, mu_d, strength, out):
    """`transfer_reference` per colour: rgb (N, 3) float64 -> out (N, 3) float32 (the four
    matrices are this module's constants, frozen into the compiled kernel)."""
    m_lms, m_lab, m_lab_inv, m_lms_inv = M_LMS, M_LAB, M_LAB_INV, M_LMS_INV
    for i in numba.prange(rgb.shape[0]):
        lg = np.empty(3)
        lab = np.empty(3)
        for r in range(3):  # log10 of the LMS, clamped at its floor
            v = rgb[i, 0] * m_lms[r, 0] + rgb[i, 1] * m_lms[r, 1] + rgb[i, 2] * m_lms[r, 2]
            lg[r] = np.log10(LMS_FLOOR if v < LMS_FLOOR else v)  # NaN stays NaN, as np.maximum keeps it
        for r in range(3):
            x = lg[0] * m_lab[r, 0] + lg[1] * m_lab[r, 1] + lg[2] * m_lab[r, 2]
            moved = (x - mu_s[r]) * gain[r] + mu_d[r]
            lab[r] = x + strength * (moved - x)
        for r in range(3):  # back to LMS (10 ** ...)
            lg[r] = 10.0 ** (lab[0] * m_lab_inv[r, 0] + lab[1] * m_lab_inv[r, 1] + lab[2] * m_lab_inv[r, 2])
        for r in range(3):
            v = lg[0] * m_lms_inv[r, 0] + lg[1] * m_lms_inv[r, 1] + lg[2] * m_lms_inv[r, 2]
            out[i, r] = np.float32(0.0 if v < 0.0 else (1.0 if v > 1.0 else v))  # np.clip, NaN kept


def transfer_reference(rgb: np.ndarray, src: LabStats, dst: LabStats, strength: float) -> np.ndarray:
    """`transfer` by its definition, in numpy (the kernel's reference)."""
    if strength == 0.0:
        return np.asarray(rgb, np.float32)
    lab = rgb_to_lab(rgb)
    mu_s, sd_s = np.asarray(src.mean), np.maximum(np.asarray(src.std), STD_FLOOR)
    mu_d, sd_d = np.asarray(dst.mean), np.asarray(dst.std)
    moved = (lab - mu_s) * (sd_d / sd_s) + mu_d
    out = lab_to_rgb(lab + strength * (moved - lab))
    return np.clip(out, 0.0, 1.0).astype(np.float32)


# A winter street without snow: bare wet asphalt, grey facades, dull brown-olive vegetation,
# blue-grey shade (linear RGB). Its statistics are the `winter` preset's target.
WINTER_PALETTE = np.array([
    [0.060, 0.064, 0.072], [0.085, 0.090, 0.100], [0.30, 0.31, 0.33], [0.42, 0.43, 0.45],
    [0.20, 0.16, 0.13], [0.055, 0.060, 0.045], [0.08, 0.075, 0.06], [0.13, 0.15, 0.19],
    [0.24, 0.26, 0.31], [0.16, 0.11, 0.09], [0.50, 0.52, 0.56], [0.035, 0.035, 0.04],
])
PRESETS: dict[str, LabStats] = {"winter": LabStats.of(WINTER_PALETTE)}
"""Named style targets (`Snow(style=...)`: a preset name, or else a style image path)."""

