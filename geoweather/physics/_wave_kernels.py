"""Numba kernels of `physics.waves` (compiled on first use, cached on disk): the same algorithm
per ray as their plain numpy references `waves.intersect_numpy` and `waves.height_and_gradient`,
without (N, K) temporaries, on all cores."""
from __future__ import annotations

import numpy as np

from ..jit import numba as nb  # configured once for the package (the workqueue threading layer)

from .waves import MAX_SCAN, NEWTON_TOL_M, PARALLEL_DN  # waves imports this module lazily: no cycle


@nb.njit(cache=True, inline="always")
def _height(k, amp, omega, phase, px, py, t):
    h = 0.0
    for j in range(amp.shape[0]):
        h += amp[j] * np.sin(k[j, 0] * px + k[j, 1] * py - omega[j] * t + phase[j])
    return h


@nb.njit(parallel=True, cache=True, fastmath=True)
def isect(k, amp, omega, phase, oxy, oh, h0, dxy, dh, t, steps, a, scan, out_s, out_above, out_grad):
    """waves.intersect_numpy per ray. Precision boundary: each component's phase at the origin,
    k.o - omega t + phi, is formed in float64 and reduced mod 2 pi, then the sines along the ray
    (phase + s k.d) are float32 (1.8x faster; the height error, ~amplitude x 1e-5 for rays
    100 m long, stays below NEWTON_TOL_M). Also returns the height gradient at the crossing."""
    m = amp.shape[0]
    two_pi = 2.0 * np.pi
    for i in nb.prange(oh.shape[0]):
        # the surface under the origin (h0) decides which side the ray starts on
        above = oh[i] >= h0[i]
        out_above[i] = above
        out_s[i] = np.inf
        out_grad[i, 0] = 0.0
        out_grad[i, 1] = 0.0
        # parallel to the plane, or moving away from the surface: no crossing
        if above:
            if not dh[i] < -PARALLEL_DN:
                continue
        elif not dh[i] > PARALLEL_DN:
            continue
        if a == 0.0:  # calm water: closed form
            out_s[i] = -oh[i] / dh[i]
            continue
        al = np.empty(m, np.float32)  # phase at the origin, reduced to [0, 2 pi)
        be = np.empty(m, np.float32)  # k . d: phase per metre along the ray
        ak = np.empty(m, np.float32)
        for j in range(m):
            x0 = k[j, 0] * oxy[i, 0] + k[j, 1] * oxy[i, 1] - omega[j] * t + phase[j]
            al[j] = x0 - two_pi * np.floor(x0 / two_pi)
            be[j] = k[j, 0] * dxy[i, 0] + k[j, 1] * dxy[i, 1]
            ak[j] = amp[j]
        s_top = (a - oh[i]) / dh[i]
        s_bot = (-a - oh[i]) / dh[i]
        lo = max(s_top if above else s_bot, 0.0)
        hi = s_bot if above else s_top
        sign = 1.0 if above else -1.0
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
                hh += ak[j] * np.sin(al[j] + bf * be[j])
            if sign * (oh[i] + b * dh[i] - hh) <= 0:
                hi = b
                break
            a_ = b
        lo = a_  # the last sample with a positive residual
        x = min(max(-oh[i] / dh[i], lo), hi)
        gx = 0.0
        gy = 0.0
        for _ in range(steps):
            xf = np.float32(x)
            hh = np.float32(0.0)
            gd = np.float32(0.0)
            cx = np.float32(0.0)
            cy = np.float32(0.0)
            for j in range(m):
                arg = al[j] + xf * be[j]
                hh += ak[j] * np.sin(arg)
                c = ak[j] * np.cos(arg)
                gd += c * be[j]
                cx += c * np.float32(k[j, 0])
                cy += c * np.float32(k[j, 1])
            gx = cx
            gy = cy
            g = sign * (oh[i] + x * dh[i] - hh)
            dg = sign * (dh[i] - gd)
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
        out_s[i] = x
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
