"""Participating media: Beer–Lambert transmittance and in-scattering (pure formulas).

A medium with extinction sigma(x) [1/m] attenuates radiance L along a segment of length s as
L' = T L + (1 - T) c with T = exp(-tau), tau = integral of sigma over the segment, for a medium
whose in-scattered radiance is a constant colour c (WeatherCity's fog, its Eq. 1).
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import numba

KOSCHMIEDER = float(-np.log(0.02))
"""3.912: the meteorological optical range V (2 % contrast threshold) has sigma = 3.912 / V."""

# exp() of arguments beyond this overflows float64; optical depths past it are "opaque" anyway.
_EXP_LIMIT = 700.0
# Below this |x| the series form of (1 - exp(-x)) / x is used (horizontal rays).
_SERIES_EPS = 1e-6
# Optical depths past ~104 give T below float32's smallest subnormal: clipped before the cast.
_TAU_OPAQUE = 104.0


def sigma_from_visibility(visibility_m: float) -> float:
    """Extinction coefficient [1/m] for a meteorological optical range [m] (Koschmieder)."""
    return KOSCHMIEDER / visibility_m


def transmittance(tau: np.ndarray) -> np.ndarray:
    """T = exp(-tau); tau = inf gives exactly 0."""
    return np.exp(-np.asarray(tau))


def optical_depth_homogeneous(sigma: float, dist: np.ndarray) -> np.ndarray:
    """tau = sigma * s. dist: (N,) metres, inf allowed (-> inf, or 0 when sigma == 0)."""
    dist = np.asarray(dist, dtype=np.float64)
    if sigma == 0.0:  # zero density: no extinction even for rays to infinity (avoid 0 * inf)
        return np.zeros_like(dist)
    return sigma * dist


def layer_length(top_m: float, origin_z: np.ndarray, dir_z: np.ndarray, dist: np.ndarray,
                 far_m: float = np.inf) -> np.ndarray:
    """Length of the part of each ray segment [0, min(dist, far_m)] that lies below the height
    `top_m` (the layer {z < top}). origin_z, dir_z, dist: (N,), dist may be inf; far_m may be
    inf too (an unbounded layer: a horizontal ray inside it then has infinite length).

    Rays that start inside go up to the top (dz > 0) or stay inside (dz <= 0); rays that start
    above enter at t = (top - oz) / dz when going down, and never otherwise."""
    oz = np.asarray(origin_z, dtype=np.float64)
    dz = np.asarray(dir_z, dtype=np.float64)
    s = np.minimum(np.asarray(dist, dtype=np.float64), float(far_m))
    inside = oz < top_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t_top = (top_m - oz) / dz  # where the ray crosses the top (either way); nan/inf when dz = 0
    up = dz > 0
    down = dz < 0
    # inside: up -> min(s, t_top); level or down -> s.   above: down -> max(s - t_top, 0); else 0.
    length_in = np.where(up, np.minimum(s, np.where(up, t_top, 0.0)), s)
    length_above = np.where(down, np.maximum(s - np.where(down, t_top, 0.0), 0.0), 0.0)
    return np.where(inside, length_in, length_above)


def layer_breaks(top_m: float, origin_z: np.ndarray, dir_z: np.ndarray, far_m: float = np.inf) -> np.ndarray:
    """(N, 2) distances along each ray where a homogeneous layer's extinction can change: its
    crossing of z = top_m (inf where the ray never crosses it) and far_m. Between them, and
    before and after, the layer's extinction is constant along the ray."""
    oz = np.asarray(origin_z, dtype=np.float64)
    dz = np.asarray(dir_z, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_top = (top_m - oz) / dz
    t_top = np.where(np.isfinite(t_top) & (t_top > 0), t_top, np.inf)
    return np.stack([t_top, np.full_like(t_top, float(far_m))], axis=1)


def composite_media(media, radiance: np.ndarray, origins: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Radiance (N, 3) float32 after several media that share the same air (fog and rain), each
    with its own in-scatter colour. Applying one medium after another would put the whole of the
    first behind the whole of the second (a sky seen through 80 m of fog and 1.5 km of rain came
    out rain-grey, the fog's part of the ray painted over by the rain's far part). Instead the ray
    is cut at every medium's `breaks` (where its extinction changes), and the intervals are
    composited from far to near, each with its total optical depth sum_i tau_i and the colour
    sum_i tau_i c_i / sum_i tau_i: exact where every medium is homogeneous between its breaks
    (layers), the tau-weighted colour where one is not (height-falloff fog)."""
    n = len(dirs)
    o = np.broadcast_to(np.asarray(origins, np.float64).reshape(-1, 3), (n, 3))
    v = np.asarray(dirs, np.float64).reshape(-1, 3)
    d = np.asarray(dist, np.float64).reshape(-1)
    cuts = [m.breaks(o, v) for m in media if hasattr(m, "breaks")]
    b = np.concatenate([np.zeros((n, 1))] + cuts + [d[:, None]], axis=1)
    b = np.sort(np.minimum(b, d[:, None]), axis=1)  # breaks past the segment's end fall on it
    k = b.shape[1]
    with np.errstate(invalid="ignore"):
        widths = np.diff(b, axis=1)  # inf - inf (two breaks at a sky ray's end) is nan: not > 0
    taus = []
    for m in media:
        at = np.stack([np.asarray(m.optical_depth(o, v, b[:, j]), np.float64) for j in range(k)], axis=1)
        with np.errstate(invalid="ignore"):
            step = np.diff(at, axis=1)  # (N, k - 1) per interval; inf - inf (two ends at inf) is nothing
        taus.append(np.where(widths > 0, np.nan_to_num(step, nan=0.0, posinf=np.inf), 0.0))
    colors = [np.asarray(m.color, np.float64).reshape(3) for m in media]
    out = np.asarray(radiance, np.float64).copy()
    for j in range(k - 2, -1, -1):  # far to near
        tot = sum(t[:, j] for t in taus)
        hit = tot > 0
        if not hit.any():
            continue
        tj = tot[hit]
        col = sum(t[hit, j, None] * c for t, c in zip(taus, colors)) / np.where(np.isfinite(tj), tj, 1.0)[:, None]
        inf = ~np.isfinite(tj)
        if inf.any():  # an infinite interval: the colour of the media infinite there
            col[inf] = sum(np.isinf(t[hit, j])[inf, None] * c for t, c in zip(taus, colors)) / \
                sum(np.isinf(t[hit, j])[inf] for t in taus)[:, None]
        trans = np.exp(-tj)[:, None]
        out[hit] = out[hit] * trans + col * (1.0 - trans)
    return out.astype(np.float32)


def optical_depth_layer(sigma: float, top_m: float, origin_z: np.ndarray, dir_z: np.ndarray, dist: np.ndarray,
                        far_m: float = np.inf) -> np.ndarray:
    """tau of a homogeneous layer of extinction sigma [1/m] below z = top_m, clear beyond the
    distance far_m along each ray: sigma * `layer_length`. sigma == 0 gives exactly 0 (no 0 * inf)."""
    length = layer_length(top_m, origin_z, dir_z, dist, far_m)
    if sigma == 0.0:
        return np.zeros_like(length)
    return sigma * length


def _one_minus_exp_over_x(x: np.ndarray) -> np.ndarray:
    """(1 - exp(-x)) / x, stable at x -> 0 (-> 1) and for large |x| (no 0/0, no inf/inf)."""
    x = np.asarray(x, dtype=np.float64)
    small = np.abs(x) < _SERIES_EPS
    xs = np.where(small, 1.0, x)
    out = -np.expm1(-np.minimum(xs, _EXP_LIMIT)) / xs
    return np.where(small, 1.0 - 0.5 * x, out)


def optical_depth_exponential(
    sigma0: float,
    scale_height_m: float,
    base_height_m: float,
    origin_z: np.ndarray,
    dir_z: np.ndarray,
    dist: np.ndarray,
) -> np.ndarray:
    """Optical depth through sigma(z) = sigma0 exp(-(z - z0) / H), along a ray for length s.

    tau = sigma0 e^{-(o_z - z0)/H} * s * (1 - e^{-x}) / x,  x = s d_z / H   (closed form of the
    integral over t of sigma0 exp(-(o_z + t d_z - z0)/H)). Stable for horizontal rays (x -> 0,
    tau -> sigma0 e^{..} s), for rays to infinity (s = inf: tau = sigma0 e^{..} H / d_z upward,
    inf downward or horizontal) and for huge densities (tau -> inf, T -> 0, never NaN).
    origin_z, dir_z, dist: (N,) — dir_z is the z component of the unit direction.
    """
    oz = np.asarray(origin_z, dtype=np.float64)
    dz = np.asarray(dir_z, dtype=np.float64)
    s = np.asarray(dist, dtype=np.float64)
    if sigma0 == 0.0:
        return np.zeros(np.broadcast(oz, dz, s).shape)
    h = float(scale_height_m)
    # log of the density at the origin; clipped so exp() cannot overflow (tau is then "opaque").
    log_rho0 = np.minimum(-(oz - base_height_m) / h, _EXP_LIMIT)
    with np.errstate(over="ignore"):  # an infinite density is a correct answer: opaque
        rho0 = sigma0 * np.exp(log_rho0)
    inf = ~np.isfinite(s)
    s_fin = np.where(inf, 0.0, s)
    x = s_fin * dz / h
    # For x << 0 (looking down from high up) (1 - e^-x)/x is huge: compute its log instead.
    big_neg = x < -_EXP_LIMIT
    finite_part = rho0 * s_fin * _one_minus_exp_over_x(np.where(big_neg, 0.0, x))
    with np.errstate(over="ignore", divide="ignore"):
        # ln((e^{-x} - 1)/(-x)) ~ -x - ln(-x) for x << 0
        xb = np.where(big_neg, x, -1.0)
        log_big = np.log(rho0 * np.maximum(s_fin, 1e-300)) + (-xb - np.log(-xb))
        big_part = np.exp(np.minimum(log_big, _EXP_LIMIT))
    tau = np.where(big_neg, big_part, finite_part)
    # Infinite segments: converge only for upward rays, to rho0 * H / d_z.
    with np.errstate(divide="ignore", over="ignore"):
        tau_inf = np.where(dz > 0, rho0 * h / np.where(dz > 0, dz, 1.0), np.inf)
    return np.where(inf, tau_inf, tau)


def fog_blend(radiance: np.ndarray, tau: np.ndarray, color: np.ndarray) -> np.ndarray:
    """L' = T L + (1 - T) c. radiance: (N, 3); tau: (N,); color: (3,). -> (N, 3) float32."""
    t = np.exp(-np.minimum(np.asarray(tau), _TAU_OPAQUE)).astype(np.float32)[:, None]
    c = np.asarray(color, dtype=np.float32)
    return (radiance * t + c * (1.0 - t)).astype(np.float32)


# --- the fast path of a homogeneous layer (fog without falloff, the rain's medium) ------------------

@numba.njit(cache=True)
def _layer_tu(z0, d, dist, sigma, top_m, far_m):
    """One ray's (T, 1 - T) float32 through a homogeneous layer: float64 length and optical
    depth as `layer_length`, as `fog_blend` casts them."""
    s = min(dist, far_m)
    if z0 < top_m:  # inside the layer: up to the top when rising, else the whole segment
        length = min(s, (top_m - z0) / d) if d > 0 else s
    else:  # above it: only a descending ray enters, at t_top
        length = max(s - (top_m - z0) / d, 0.0) if d < 0 else 0.0
    t = np.float32(math.exp(-min(sigma * length, _TAU_OPAQUE)))
    return t, np.float32(1.0) - t


@numba.njit(parallel=True, cache=True)
def _layer_blend_kernel(radiance, oz, oz_stride, dz, dist, sigma, top_m, far_m, color, out):
    """`fog_blend(radiance, optical_depth_layer(...), color)` per ray, fused (`_layer_tu`),
    float32 blend as `fog_blend`. oz_stride 0: one origin. dz, dist: float32 or float64, any
    stride (read as float64, exactly what converting them first gave)."""
    n = radiance.shape[0]
    for i in numba.prange(n):
        t, u = _layer_tu(oz[i * oz_stride], np.float64(dz[i]), np.float64(dist[i]), sigma, top_m, far_m)
        for c in range(3):
            out[i, c] = radiance[i, c] * t + color[c] * u


def layer_blend(radiance: np.ndarray, sigma: float, top_m: float, origin_z: np.ndarray, dir_z: np.ndarray,
                dist: np.ndarray, color: np.ndarray, far_m: float = np.inf) -> np.ndarray:
    """Radiance (N, 3) float32 after a homogeneous layer of extinction sigma > 0 [1/m] below
    z = top_m, clear beyond far_m along each ray, in-scattering `color` (3,): one parallel pass,
    the same as `fog_blend(radiance, optical_depth_layer(...), color)` (its reference; within
    float32 rounding, test_layer_blend_equals_reference). origin_z: (N,) or (1,) (one origin);
    dir_z, dist: (N,), dist may be inf."""
    rad = np.ascontiguousarray(radiance, dtype=np.float32).reshape(-1, 3)
    if sigma == 0.0:  # zero density: nothing changes, even along rays to infinity (no 0 * inf)
        return rad.copy()
    oz = np.ascontiguousarray(origin_z, dtype=np.float64).reshape(-1)
    n = rad.shape[0]
    if oz.shape[0] not in (1, n):
        raise ValueError(f"layer_blend: origin_z has {oz.shape[0]} entries for {n} rays")
    out = np.empty_like(rad)
    _layer_blend_kernel(rad, oz, 0 if oz.shape[0] == 1 else 1, _float_rows(dir_z), _float_rows(dist), float(sigma),
                        float(top_m), float(far_m), np.ascontiguousarray(color, dtype=np.float32), out)
    return out


def _float_rows(a) -> np.ndarray:
    """(N,) float32 or float64 as given (a strided view stays one: the kernels read it as
    float64), anything else as float64; no copy of a camera's dirs[:, 2] or its depths."""
    a = np.asarray(a).reshape(-1)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)


@numba.njit(cache=True, inline="always")
def _layers_ray(L0, L1, L2, M0, M1, M2, z0, vz, end, sigma, top, far, color, b):
    """Two radiances (L0, L1, L2) and (M0, M1, M2) at the end of one ray through homogeneous
    layers, far to near (the body of `composite_layers`), over one sort of its breaks. b:
    (2 + 2m,) scratch for them. -> (L0, L1, L2, M0, M1, M2) float64. Inlined, with an insertion
    sort of the few breaks (numba's general sort and the call cost 6-8x the whole walk, measured
    on 800k reflected rays through fog and rain's medium; the order is the same)."""
    m = sigma.shape[0]
    b[0], b[1] = 0.0, end
    k = 2
    for q in range(m):
        t_top = (top[q] - z0) / vz if vz != 0.0 else np.inf
        b[k] = min(t_top, end) if t_top > 0.0 else end
        b[k + 1] = min(far[q], end)
        k += 2
    for x in range(1, k):  # insertion sort: k = 2 + 2m is a handful
        v = b[x]
        y = x - 1
        while y >= 0 and b[y] > v:
            b[y + 1] = b[y]
            y -= 1
        b[y + 1] = v
    for j in range(k - 2, -1, -1):  # far to near
        a, c = b[j], b[j + 1]
        if not c > a:
            continue
        mid = a + 1.0 if c == np.inf else 0.5 * (a + c)
        tot, c0, c1, c2, n_inf, i0, i1, i2 = 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0
        for q in range(m):
            if sigma[q] > 0.0 and mid < far[q] and z0 + mid * vz < top[q]:
                if c == np.inf:
                    n_inf += 1
                    i0 += color[q, 0]
                    i1 += color[q, 1]
                    i2 += color[q, 2]
                else:
                    tau = sigma[q] * (c - a)
                    tot += tau
                    c0 += tau * color[q, 0]
                    c1 += tau * color[q, 1]
                    c2 += tau * color[q, 2]
        if n_inf > 0:  # an infinite interval: the colour of the media there, nothing behind
            L0, L1, L2 = i0 / n_inf, i1 / n_inf, i2 / n_inf
            M0, M1, M2 = L0, L1, L2
        elif tot > 0.0:
            t = math.exp(-tot)
            u = (1.0 - t) / tot
            L0, L1, L2 = L0 * t + c0 * u, L1 * t + c1 * u, L2 * t + c2 * u
            M0, M1, M2 = M0 * t + c0 * u, M1 * t + c1 * u, M2 * t + c2 * u
    return L0, L1, L2, M0, M1, M2


@numba.njit(parallel=True, cache=True)
def _composite_layers_nb(radiance, oz, dz, dist, sigma, top, far, color, scratch, out):
    n = radiance.shape[0]
    o_step = 1 if oz.shape[0] > 1 else 0
    for i in numba.prange(n):
        L0, L1, L2, _, _, _ = _layers_ray(float(radiance[i, 0]), float(radiance[i, 1]), float(radiance[i, 2]), 0.0, 0.0,
                                          0.0, oz[i * o_step], dz[i], dist[i], sigma, top, far, color,
                                          scratch[numba.get_thread_id()])
        out[i, 0], out[i, 1], out[i, 2] = L0, L1, L2


def composite_layers(radiance: np.ndarray, origin_z: np.ndarray, dir_z: np.ndarray, dist: np.ndarray,
                     layers) -> np.ndarray:
    """`composite_media` for media that are all homogeneous layers, in one parallel pass (it is
    their reference). layers: (sigma, top_m, far_m, color (3,)) per medium; origin_z (N,) or
    (1,) shared, dir_z (N,), dist (N,) (inf: sky) -> (N, 3) float32."""
    rgb = np.ascontiguousarray(radiance, np.float32).reshape(-1, 3)
    out = np.empty_like(rgb)
    if len(rgb) == 0:
        return out
    sig = np.array([float(s) for s, _, _, _ in layers], np.float64)
    top = np.array([float(t) for _, t, _, _ in layers], np.float64)
    far = np.array([float(f) for _, _, f, _ in layers], np.float64)
    col = np.array([np.asarray(c, np.float64).reshape(3) for _, _, _, c in layers], np.float64).reshape(-1, 3)
    _composite_layers_nb(rgb, np.ascontiguousarray(origin_z, np.float64).reshape(-1),
                         np.ascontiguousarray(dir_z, np.float64).reshape(-1),
                         np.ascontiguousarray(dist, np.float64).reshape(-1), sig, top, far, col,
                         np.empty((numba.config.NUMBA_NUM_THREADS, 2 + 2 * len(sig))), out)
    return out


# --- a premultiplied layer over the frame, each through the media at its own depth ---------------
@numba.njit(parallel=True, cache=True)
def _over_layer_kernel(rgb, color, alpha, oz, oz_stride, dz, dist, sigma, top_m, far_m, fog):
    """`over_through_layers` for one layer, in place; pixels with alpha 0 are left as they are."""
    n = rgb.shape[0]
    one = np.float32(1.0)
    for i in numba.prange(n):
        a = alpha[i]
        if not a > 0:
            continue  # no particle here: rgb (1 - 0) + (M(0) - M(0)) is rgb exactly
        t, u = _layer_tu(oz[i * oz_stride], dz[i], dist[i], sigma, top_m, far_m)
        keep = one - a
        for c in range(3):
            s = fog[c] * u  # M(0): what the medium scatters in in front of the particle
            rgb[i, c] = rgb[i, c] * keep + ((color[i, c] * t + s) - keep * s)


@numba.njit(parallel=True, cache=True)
def _over_layers_kernel(rgb, color, alpha, oz, dz, dist, sigma, top, far, fog, scratch):
    """`over_through_layers` for several layers, in place: M(C) and M(0) of a pixel in one walk
    over its breaks (`_layers_ray`), float32 as `composite_layers` returns them."""
    n = rgb.shape[0]
    o_step = 1 if oz.shape[0] > 1 else 0
    one = np.float32(1.0)
    for i in numba.prange(n):
        a = alpha[i]
        if not a > 0:
            continue
        z0 = oz[i * o_step]
        f0, f1, f2, s0, s1, s2 = _layers_ray(float(color[i, 0]), float(color[i, 1]), float(color[i, 2]), 0.0, 0.0, 0.0,
                                             z0, dz[i], dist[i], sigma, top, far, fog, scratch[numba.get_thread_id()])
        keep = one - a
        rgb[i, 0] = rgb[i, 0] * keep + (np.float32(f0) - keep * np.float32(s0))
        rgb[i, 1] = rgb[i, 1] * keep + (np.float32(f1) - keep * np.float32(s1))
        rgb[i, 2] = rgb[i, 2] * keep + (np.float32(f2) - keep * np.float32(s2))


def over_through_layers(rgb: np.ndarray, color: np.ndarray, alpha: np.ndarray, origin_z: np.ndarray,
                        dir_z: np.ndarray, dist: np.ndarray, layers) -> None:
    """Over-composite a premultiplied layer (color (N, 3), alpha (N,), at distance dist (N,)
    along each ray) onto rgb (N, 3) float32, in place, each through the homogeneous layers
    `layers` ((sigma, top_m, far_m, color) per medium, sigma > 0) at its own distance:
    rgb (1 - a) + M_d(C) - (1 - a) M_d(0), M_d the media over [0, d] (affine in the radiance:
    M(L) = T L + S, so this is T C + a S, a particle fogged like a surface at its depth). One
    pass over the pixels with alpha > 0, bit for bit the two-call form
    rgb (1 - a) + (M(C) - (1 - a) M(0)) of `layer_blend` (one layer) or `composite_layers`
    (several); origin_z (N,) or (1,) (one origin), dir_z (N,)."""
    n = len(rgb)
    if rgb.dtype != np.float32 or not rgb.flags.c_contiguous or rgb.shape != (n, 3):
        raise ValueError("over_through_layers: rgb must be a C-contiguous (N, 3) float32 array (it is written in place)")
    if n == 0 or not layers:
        if n and not layers:
            raise ValueError("over_through_layers: no layers (composite without media directly)")
        return
    col = np.ascontiguousarray(color, np.float32).reshape(n, 3)
    a = np.ascontiguousarray(alpha, np.float32).reshape(n)
    oz = np.ascontiguousarray(origin_z, np.float64).reshape(-1)
    if oz.shape[0] not in (1, n):
        raise ValueError(f"over_through_layers: origin_z has {oz.shape[0]} entries for {n} rays")
    dz = np.ascontiguousarray(dir_z, np.float64).reshape(n)
    d = np.ascontiguousarray(dist, np.float64).reshape(n)
    if not all(float(x[0]) > 0 for x in layers):  # 0 inf is NaN in the kernels: clear air is no layer
        raise ValueError("over_through_layers: every layer needs sigma > 0 (leave clear air out)")
    if len(layers) == 1:
        sig, top, far, fog = layers[0]
        _over_layer_kernel(rgb, col, a, oz, 0 if oz.shape[0] == 1 else 1, dz, d, float(sig), float(top), float(far),
                           np.ascontiguousarray(fog, np.float32).reshape(3))
        return
    sig = np.array([float(x[0]) for x in layers], np.float64)
    top = np.array([float(x[1]) for x in layers], np.float64)
    far = np.array([float(x[2]) for x in layers], np.float64)
    fog = np.array([np.asarray(x[3], np.float64).reshape(3) for x in layers], np.float64).reshape(-1, 3)
    _over_layers_kernel(rgb, col, a, oz, dz, d, sig, top, far, fog, np.empty((numba.config.NUMBA_NUM_THREADS, 2 + 2 * len(sig))))
