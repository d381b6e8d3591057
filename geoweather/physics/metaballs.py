"""Metaball snow: the kernel, the density sum, its threshold, and the weights that feed it.

ClimateNeRF supp. §1.2-1.3 models accumulated snow as metaballs centred on surface points
x_i: the snow density is sigma_snow(x) = sum_i K(|x - x_i|, R_i, sigma_i) (Eq. 17 / 22), and
the snow occupies where the sigmoid of Eq. 18, sigmoid(a (sigma_snow(x) - tau_snow)), exceeds
one half, i.e. the level set sigma_snow = tau_snow is the cover's surface.

The kernel here is the compact polynomial (1 - r^2 / R^2)^3 (the "poly6" metaball falloff of
Muller et al. 2003): smooth, zero with zero slope at r = R, so evaluation is local (a hash grid
or a KD-tree over the centres finds every ball that touches a point), and the density of a flat
layer of balls has a closed form, which is what maps tau_snow to a depth in metres:

    one ball of amplitude w per area A of a flat surface, all of radius R, at height z above it
    F(z) = (w / A) * integral over the plane of K = w * pi R^2 / (4 A) * (1 - z^2 / R^2)^4

so a cover of depth d on open flat ground (w = 1) needs tau = pi R^2 / (4 A) * (1 - d^2/R^2)^4
(`tau_for_depth`), and a surface whose balls have amplitude w or radius R_k < R is covered to
the depth where F = tau (`layer_depth`): thinner on thin structures and in partial shelter.

All functions are pure numpy; `field_reference` is the plain path (scipy cKDTree) that the
numba hash grid in `metaball_grid` is tested against.
"""
from __future__ import annotations

import numpy as np

# Eq. 18's sigmoid steepness does not change the 0.5 level set; it only matters for the
# volume-rendered occupancy (`occupancy`), kept for reference renders.
OCCUPANCY_SHARPNESS = 50.0
# Slope weight sigmoid(a' (n.up - cos theta0)) (supp. §1.3): a' = 40 makes the weight go from
# 0.93 to 0.07 across theta0 -+ 5 degrees near 50 degrees (d cos / d theta ~ 0.77 / rad).
SLOPE_SHARPNESS = 40.0
# |grad sigma| below this fraction of (max amplitude / radius) is "zero": the normal falls back.
ZERO_GRADIENT_REL = 1e-6
# Max of |dK/dr| / (sigma / R) for the poly6 kernel, at r = R / sqrt(5): 6 x (1 - x^2)^2.
POLY6_LIPSCHITZ = 6.0 / np.sqrt(5.0) * (1.0 - 1.0 / 5.0) ** 2


def kernel(r: np.ndarray, radius: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """K(r, R, sigma) = sigma (1 - r^2/R^2)^3 for r < R, else 0 (ClimateNeRF supp. Eq. 17).

    r, radius, sigma: broadcastable float arrays (metres, metres, density). -> same shape.
    """
    r = np.asarray(r, np.float64)
    radius = np.asarray(radius, np.float64)
    u = 1.0 - (r * r) / (radius * radius)
    return np.where(u > 0.0, np.asarray(sigma, np.float64) * u**3, 0.0)


def kernel_gradient(offset: np.ndarray, radius: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """d K / d x for offset = x - x_i (..., 3): -6 sigma (1 - r^2/R^2)^2 offset / R^2 inside."""
    offset = np.asarray(offset, np.float64)
    r2 = np.einsum("...k,...k->...", offset, offset)
    radius = np.asarray(radius, np.float64)
    u = 1.0 - r2 / (radius * radius)
    g = np.where(u > 0.0, -6.0 * np.asarray(sigma, np.float64) * u * u / (radius * radius), 0.0)
    return g[..., None] * offset


def flat_layer_field(z: np.ndarray, *, radius: float, area_per_ball: float, weight: float = 1.0) -> np.ndarray:
    """Mean density at height z above an infinite flat layer of balls (closed form above).

    z: (...,) metres; radius R; area_per_ball A (m^2 of surface per ball); weight w.
    """
    z = np.asarray(z, np.float64)
    u = np.clip(1.0 - z * z / (radius * radius), 0.0, None)
    return weight * np.pi * radius**2 / (4.0 * area_per_ball) * u**4


def tau_for_depth(depth_m: float, *, radius: float, area_per_ball: float) -> float:
    """tau_snow that puts the cover `depth_m` above open flat fully exposed ground (w = 1).

    Needs 0 < depth_m < radius: the cover can be no thicker than the largest balls reach.
    """
    if not 0.0 < depth_m < radius:
        raise ValueError(f"depth {depth_m} m must be in (0, {radius}) m (the largest metaball radius)")
    return float(flat_layer_field(depth_m, radius=radius, area_per_ball=area_per_ball))


def layer_depth(tau: float, *, radius: float, area_per_ball: float, weight: float = 1.0) -> np.ndarray:
    """Inverse of `flat_layer_field`: the height where a flat layer's density falls to tau.

    0 where the layer never reaches tau (weight too low). weight: (...,) -> (...,) metres.
    """
    peak = np.asarray(weight, np.float64) * np.pi * radius**2 / (4.0 * area_per_ball)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(peak > tau, (tau / peak) ** 0.25, 1.0)
    return radius * np.sqrt(np.clip(1.0 - frac, 0.0, 1.0))


def amplitude_for_weight(weight: np.ndarray, *, depth_per_radius: float, knee: float = 0.0) -> np.ndarray:
    """Ball amplitude under which a flat layer of balls of one nest reaches the cover's tau at
    weight x its full depth: snow deepens in proportion to the flakes that land (the weight,
    slope x fall visibility), instead of the amplitude being the weight itself, under which a
    layer carries no snow at all below w = tau / peak ((1 - rho^2)^4, 0.69 at the default depth
    of 0.3 radii) and its full depth at 1: a step on noisy weights.

    With rho = depth / R (the same for every nest: each nest's depth is rho R_k), a flat layer of
    amplitude a reaches tau at z where a (1 - z^2 / R^2)^4 = (1 - rho^2)^4, so
    a(w) = ((1 - rho^2) / (1 - w^2 rho^2))^4: 1 at w = 1, (1 - rho^2)^4 as w -> 0 (a cover of
    no depth), 0 where w = 0. `layer_depth` of it is exactly w rho R (the test).
    knee: below this weight the amplitude falls linearly to 0 at w = 0 (a(knee) w / knee) instead
    of staying near (1 - rho^2)^4: fields add, so layers that overlap (a fur's stacked sheets, a
    noisy wall's bumps) each at a(0+) = 0.69 made near-full snow together whatever their weights;
    below the knee a lone layer holds less than w x depth (none under w = knee (1 - rho^2)^4 /
    a(knee)). 0: exact linear depth everywhere; 1: the amplitude is w (plain "amplitude").
    weight: (...,) in [0, 1]; depth_per_radius in (0, 1); knee in [0, 1]. -> (...,) float64."""
    w = np.clip(np.asarray(weight, np.float64), 0.0, 1.0)
    rho2 = float(depth_per_radius) ** 2

    def exact(x):
        return ((1.0 - rho2) / (1.0 - x * x * rho2)) ** 4

    a = exact(w)
    if knee > 0:
        a = np.where(w < knee, exact(float(knee)) * w / float(knee), a)
    return np.where(w > 0, a, 0.0)


def sigmoid(x: np.ndarray) -> np.ndarray:
    """1 / (1 + exp(-x)), overflow-safe."""
    x = np.asarray(x, np.float64)
    return np.where(x >= 0, 1.0 / (1.0 + np.exp(-np.abs(x))), np.exp(-np.abs(x)) / (1.0 + np.exp(-np.abs(x))))


def occupancy(field: np.ndarray, tau: float, *, sharpness: float = OCCUPANCY_SHARPNESS) -> np.ndarray:
    """Eq. 18: sigmoid(a (sigma_snow - tau)); 0.5 exactly on the cover's surface."""
    return sigmoid(sharpness * (np.asarray(field, np.float64) - tau))


def slope_weight(normals: np.ndarray, up: np.ndarray, max_slope_deg: float, *, sharpness: float = SLOPE_SHARPNESS) -> np.ndarray:
    """sigmoid(a' (n . up - cos theta0)) (supp. §1.3): ~1 on flat ground, ~0 on walls and ceilings.

    normals: (N, 3) unit; up: (3,) unit. -> (N,) float64 in (0, 1).
    """
    c = np.asarray(normals, np.float64) @ np.asarray(up, np.float64)
    return sigmoid(sharpness * (c - np.cos(np.radians(max_slope_deg))))


def gradient_normals(grad: np.ndarray, fallback: np.ndarray, *, scale: float) -> np.ndarray:
    """Outward unit normals n = -grad sigma / |grad sigma| of the cover.

    grad: (N, 3); fallback: (N, 3) or (3,) unit, used where the gradient vanishes (the middle of
    a symmetric cluster of balls, or a point no ball reaches); scale: a typical |grad| (max
    amplitude / radius) that sets what "zero" means. -> (N, 3) float32 unit.
    """
    grad = np.asarray(grad, np.float64)
    norm = np.linalg.norm(grad, axis=-1, keepdims=True)
    zero = norm < ZERO_GRADIENT_REL * scale
    # Zero gradient: no preferred direction in the field; use the surface the snow lies on.
    n = np.divide(-grad, norm, out=np.zeros_like(grad), where=~zero)
    fb = np.broadcast_to(np.asarray(fallback, np.float64), grad.shape)
    n = np.where(zero, fb, n)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def field_reference(points: np.ndarray, centres: np.ndarray, radii: np.ndarray, sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sigma_snow and its gradient at points, through a KD-tree: the plain reference path.

    points: (N, 3); centres: (M, 3); radii, sigmas: (M,). -> (field (N,), grad (N, 3)) float64.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, np.float64).reshape(-1, 3)
    f = np.zeros(len(points))
    g = np.zeros((len(points), 3))
    if len(centres) == 0 or len(points) == 0:
        return f, g
    tree = cKDTree(np.asarray(centres, np.float64))
    near = tree.query_ball_point(points, r=float(np.max(radii)))
    counts = np.fromiter((len(x) for x in near), np.int64, len(near))
    if counts.sum() == 0:
        return f, g
    pi = np.repeat(np.arange(len(points)), counts)
    bi = np.concatenate([np.asarray(x, np.int64) for x in near])
    off = points[pi] - np.asarray(centres, np.float64)[bi]
    r = np.linalg.norm(off, axis=1)
    np.add.at(f, pi, kernel(r, radii[bi], sigmas[bi]))
    np.add.at(g, pi, kernel_gradient(off, radii[bi], sigmas[bi]))
    return f, g
