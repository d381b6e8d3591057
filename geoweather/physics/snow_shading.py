"""How snow looks (ClimateNeRF supp. Eq. 19 / 22): albedo, shadow term and wrap ("warp") lighting.

    L = colour * A(c) * Phi(n) * (beta_s V_s E_sun + V_s0 E_sky)
    A(c)  = (c + c0) / (1 + c0)          c: greyscale of the surface under the snow (Eq. 19)
    Phi   = max(n . n_l + gamma, 0) / (1 + gamma)   wrap lighting toward the sun n_l (Eq. 22)
    beta_s V_s + V_s0                    V_s in [0, 1]: sun visibility (Embree shadow rays)

ClimateNeRF's shadow term multiplies a grey; here its two parts are lit by the scene's sun
(E_sun, the sun's irradiance colour) and sky (E_sky, the hemispherical ambient normalised to
unit mean), so snow in shadow turns the blue of the sky, as it does outdoors.
"""
from __future__ import annotations

import numpy as np

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
"""Rec. 709 luminance weights of linear RGB: the greyscale c of Eq. 19."""


def greyscale(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) linear RGB -> (...,) luminance."""
    return np.asarray(rgb, np.float32) @ LUMA


def snow_albedo(c: np.ndarray, c0: float) -> np.ndarray:
    """(c + c0) / (1 + c0) (Eq. 19): 1 over white, (c0 / (1 + c0)) over black. c: (...,) in [0, 1]."""
    return (np.asarray(c, np.float32) + np.float32(c0)) / np.float32(1.0 + c0)


def wrap_lighting(normals: np.ndarray, light_dir: np.ndarray, gamma: float) -> np.ndarray:
    """Phi = max(n . n_l + gamma, 0) / (1 + gamma) (Eq. 22): light wraps past the terminator.

    normals: (N, 3) unit; light_dir: (3,) unit toward the light. -> (N,) in [0, 1].
    """
    c = np.asarray(normals, np.float32) @ np.asarray(light_dir, np.float32)
    return np.maximum(c + np.float32(gamma), 0.0) / np.float32(1.0 + gamma)


def shadow_term(v_sun: np.ndarray, beta_s: float, v_s0: float) -> np.ndarray:
    """beta_s V_s + V_s0 (Eq. 19), V_s in [0, 1]."""
    return np.float32(beta_s) * np.asarray(v_sun, np.float32) + np.float32(v_s0)


def snow_radiance(c: np.ndarray, normals: np.ndarray, v_sun: np.ndarray, *, color, c0: float, beta_s: float,
                  v_s0: float, gamma: float, sun_dir: np.ndarray, sun_rgb, sky_rgb: np.ndarray) -> np.ndarray:
    """L (module docstring) for N points: c (N,), normals (N, 3) unit, v_sun (N,), sky_rgb (N, 3)
    or (3,) (unit-mean ambient colour). -> (N, 3) float32 linear RGB."""
    a = snow_albedo(c, c0) * wrap_lighting(normals, sun_dir, gamma)
    light = (np.float32(beta_s) * np.asarray(v_sun, np.float32))[:, None] * np.asarray(sun_rgb, np.float32) \
        + np.float32(v_s0) * np.asarray(sky_rgb, np.float32)
    return (np.asarray(color, np.float32) * a[:, None] * light).astype(np.float32)
