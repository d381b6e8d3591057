"""Numba kernels of `physics.waves` (compiled on first use, cached on disk): the same algorithm
per ray as their plain numpy references `waves.intersect_numpy` and `waves.height_and_gradient`,
without (N, K) temporaries, on all cores. `crossing` (one ray) is shared with the water's fused
crossing kernel (`weather/flood/_water_kernels.py`), so this module is public: other
kernels inline `crossing`, `phases_at` and the `FASTMATH` flags."""
from __future__ import annotations

import numpy as np

from ..jit import numba as nb  # configured once for the package (the workqueue threading layer)

from .waves import GRAZING_NEWTON_STEPS, MAX_MARCH, MAX_SCAN, NEWTON_TOL_M, PARALLEL_DN  # waves imports this module lazily: no cycle


@nb.njit(cache=True, inline="always")
def _height(k, amp, omega, phase, px, py, t):
    h = 0.0
    for j in range(amp.shape[0]):
        h += amp[j] * np.sin(k[j, 0] * px + k[j, 1] * py - omega[j] * t + phase[j])
    return h


# Fast-math without the no-NaN / no-inf assumptions: the crossing search returns inf for rays
# that never cross and tests a NaN Newton step, so only reassociation (to vectorize the sums over
# wave components), contraction (FMA), and the sign-of-zero / reciprocal freedoms.
FASTMATH = {"reassoc", "contract", "nsz", "arcp"}

# float32 sin and cos in one polynomial (Cephes' sinf/cosf): vectorizable over the wave
# components, where libm's sinf/cosf are scalar calls (numba has no SVML here). Range reduction
# by pi/2 in three float32 parts (Cody-Waite), exact for the |x| < ~1e4 rad of phases along a ray;
# error ~1e-7 absolute, the float32 rounding of the argument itself. `np.sin`/`np.cos` are its reference.
_TWO_OVER_PI = np.float32(0.636619772367581343)
_PI_2_A = np.float32(1.5703125)
_PI_2_B = np.float32(4.837512969970703125e-4)
_PI_2_C = np.float32(7.54978995489188216e-8)


@nb.njit(cache=True, inline="always", fastmath=FASTMATH)
def sincos32(x):
    """(sin x, cos x) of a float32 x."""
    q = np.floor(x * _TWO_OVER_PI + np.float32(0.5))
    r = ((x - q * _PI_2_A) - q * _PI_2_B) - q * _PI_2_C  # x = q pi/2 + r, |r| <= pi/4
    r2 = r * r
    s = r + r * r2 * (np.float32(-1.6666654611e-1) + r2 * (np.float32(8.3321608736e-3) + r2 * np.float32(-1.9515295891e-4)))
    c = np.float32(1.0) - np.float32(0.5) * r2 + r2 * r2 * (
        np.float32(4.166664568298827e-2) + r2 * (np.float32(-1.388731625493765e-3) + r2 * np.float32(2.443315711809948e-5)))
    qi = np.int32(q) & 3  # the quadrant (two's complement: also for negative q)
    sn = c if qi & 1 else s
    cs = s if qi & 1 else c
    if qi >= 2:
        sn = -sn
    if qi == 1 or qi == 2:
        cs = -cs
    return sn, cs


@nb.njit(parallel=True, cache=True)
def sincos32_array(x, out_s, out_c):
    """`sincos32` over an array (for its test against np.sin / np.cos)."""
    for i in nb.prange(x.shape[0]):
        out_s[i], out_c[i] = sincos32(x[i])


@nb.njit(cache=True, inline="always", fastmath=FASTMATH)
def phases_at(k, omega, phase, ox, oy, t, al):
    """al (K,) float32 <- each component's phase k.o - omega t + phi at plane point (ox, oy),
    formed in float64 and reduced to [0, 2 pi) (the precision boundary of `crossing`)."""
    two_pi = 2.0 * np.pi
    inv_two_pi = 1.0 / two_pi
    for j in range(omega.shape[0]):
        x0 = k[j, 0] * ox + k[j, 1] * oy - omega[j] * t + phase[j]
        al[j] = x0 - two_pi * np.floor(x0 * inv_two_pi)


@nb.njit(cache=True, inline="always", fastmath=FASTMATH)
def crossing(k, kx, ky, amp, oh, h0, dx, dy, dh, steps, a, scan, al, be):
    """waves.intersect_numpy for one ray (height oh over the plane, d: (dx, dy, dh) in the plane
    frame; h0 the height under its origin; al (K,) its components' phases at the origin,
    `phases_at`) -> (s, from_above, dh/dx, dh/dy at the crossing); be (K,) float32 scratch.
    Precision boundary: the phases at the origin are float64 reduced mod 2 pi, the sines along
    the ray (phase + s k.d) float32 (`sincos32`; the height error, ~amplitude x 1e-5 for rays
    100 m long, stays below NEWTON_TOL_M)."""
    m = amp.shape[0]
    # the surface under the origin (h0) decides which side the ray starts on
    above = oh >= h0
    # parallel to the plane, or moving away from the surface: no crossing
    if above:
        if not dh < -PARALLEL_DN:
            return np.inf, above, 0.0, 0.0
    elif not dh > PARALLEL_DN:
        return np.inf, above, 0.0, 0.0
    if a == 0.0:  # calm water: closed form
        return -oh / dh, above, 0.0, 0.0
    for j in range(m):
        be[j] = k[j, 0] * dx + k[j, 1] * dy  # phase per metre along the ray
    s_top = (a - oh) / dh
    s_bot = (-a - oh) / dh
    lo = max(s_top if above else s_bot, 0.0)
    hi = s_bot if above else s_top
    sign = 1.0 if above else -1.0
    if hi - lo > MAX_SCAN * scan:
        # Grazing incidence: the uniform scan would need more than MAX_SCAN samples. March with
        # safe steps instead (`waves.safe_step`), bounded below by (hi - lo) / MAX_MARCH.
        c2 = 0.0
        for j in range(m):
            c2 += amp[j] * be[j] * be[j]
        dmin = (hi - lo) / MAX_MARCH
        x = lo
        a_ = lo
        for _ in range(MAX_MARCH + 1):
            xf = np.float32(x)
            hh = np.float32(0.0)
            gd = np.float32(0.0)
            for j in range(m):
                sn, cs = sincos32(al[j] + xf * be[j])
                hh += amp[j] * sn
                gd += amp[j] * cs * be[j]
            g = sign * (oh + x * dh - hh)
            if g <= 0:
                hi = x
                break
            a_ = x
            q = sign * (dh - gd)
            # c2 = 0: the waves are constant along the ray, the residual linear: one crossing
            x = x + (max((q + np.sqrt(q * q + 2.0 * c2 * g)) / c2, dmin) if c2 > 0.0 else hi - lo)
            if x >= hi:
                break
        lo = a_
        steps = max(steps, GRAZING_NEWTON_STEPS)
    else:
        # scan for the first sign change at a quarter wavelength; the last sample would be the
        # slab's far face, where the residual is <= 0 by construction
        n_scan = min(max(np.ceil((hi - lo) / scan), 1.0), float(MAX_SCAN))
        n_scan_i = int(n_scan)
        step = (hi - lo) / n_scan
        a_ = lo
        lo0 = lo
        for q in range(1, n_scan_i):
            b = lo0 + q * step
            bf = np.float32(b)
            hh = np.float32(0.0)
            for j in range(m):
                sn, _ = sincos32(al[j] + bf * be[j])
                hh += amp[j] * sn
            if sign * (oh + b * dh - hh) <= 0:
                hi = b
                break
            a_ = b
        lo = a_  # the last sample with a positive residual
    x = min(max(-oh / dh, lo), hi)  # start at the mean-plane crossing if it is in the bracket
    gx = np.float32(0.0)
    gy = np.float32(0.0)
    for _ in range(steps):
        xf = np.float32(x)
        hh = np.float32(0.0)
        gd = np.float32(0.0)
        cx = np.float32(0.0)
        cy = np.float32(0.0)
        for j in range(m):
            sn, cs = sincos32(al[j] + xf * be[j])
            hh += amp[j] * sn
            c = amp[j] * cs
            gd += c * be[j]
            cx += c * kx[j]
            cy += c * ky[j]
        gx = cx
        gy = cy
        g = sign * (oh + x * dh - hh)
        dg = sign * (dh - gd)
        if g > 0:
            lo = x
        else:
            hi = x
        if abs(g) < NEWTON_TOL_M:
            break
        newton = x - g / dg if dg != 0.0 else np.nan
        if newton >= lo and newton <= hi:
            x = newton
        else:
            x = 0.5 * (lo + hi)
    return x, above, gx, gy


# Rays per chunk of a parallel loop: the per-ray scratch is allocated once per chunk.
CHUNK = 256


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH)
def isect(k, amp, omega, phase, oxy, oh, h0, dxy, dh, t, steps, a, scan, out_s, out_above, out_grad):
    """waves.intersect_numpy per ray (`crossing`), also returning the height gradient at the
    crossing (0 where none). Components: k (K, 2) float64, amp/omega/phase (K,) float64."""
    m = amp.shape[0]
    n = oh.shape[0]
    amp32, kx, ky = amp.astype(np.float32), k[:, 0].astype(np.float32), k[:, 1].astype(np.float32)
    for c in nb.prange((n + CHUNK - 1) // CHUNK):
        al = np.empty(m, np.float32)
        be = np.empty(m, np.float32)
        for i in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            phases_at(k, omega, phase, oxy[i, 0], oxy[i, 1], t, al)
            s, above, gx, gy = crossing(k, kx, ky, amp32, oh[i], h0[i], dxy[i, 0], dxy[i, 1], dh[i], steps, a, scan,
                                        al, be)
            out_s[i] = s
            out_above[i] = above
            out_grad[i, 0] = gx
            out_grad[i, 1] = gy


@nb.njit(parallel=True, cache=True)
def hgrad(k, amp, omega, phase, xy, t, out_h, out_g):
    for i in nb.prange(xy.shape[0]):
        hh = 0.0
        gx = 0.0
        gy = 0.0
        for j in range(amp.shape[0]):
            arg = k[j, 0] * xy[i, 0] + k[j, 1] * xy[i, 1] - omega[j] * t + phase[j]
            hh += amp[j] * np.sin(arg)
            c = amp[j] * np.cos(arg)
            gx += c * k[j, 0]
            gy += c * k[j, 1]
        out_h[i] = hh
        out_g[i, 0] = gx
        out_g[i, 1] = gy
