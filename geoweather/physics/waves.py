"""A time-animated water height field: a seeded sum of directional waves (pure formulas).

    h(x, t) = sum_k a_k sin(k_k . x - omega_k t + phi_k),   omega_k = sqrt(g |k_k|)

with x the 2D position in the water plane, wave vectors spread around the wind direction and
around the base spatial frequency, deep-water dispersion (Airy wave theory) and seeded phases.
The amplitudes sum to `amplitude_m`, so |h| <= amplitude_m everywhere: a ray meets the surface
inside the slab |height - level| <= amplitude_m, which bounds the intersection search.
Normals come from the analytic gradient: n ~ (-dh/dx, -dh/dy, 1) in the plane's frame.
Every value is a pure function of (spec, seed, x, t).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81
"""m/s^2, for the deep-water dispersion relation omega^2 = g |k|."""


@dataclass(frozen=True)
class WaveSpec:
    """What the waves look like.

    frequency_per_m: base spatial frequency (1 / wavelength) of the dominant wave; amplitude_m:
    the sum of all component amplitudes (the highest possible crest); wind_dir: (2,) direction in
    the plane's (e1, e2) frame the waves travel toward; n_waves: component count; spread_rad:
    +- angular spread of directions around the wind.
    """

    frequency_per_m: float = 0.8
    amplitude_m: float = 0.02
    wind_dir: tuple[float, float] = (1.0, 0.0)
    n_waves: int = 8
    spread_rad: float = 0.6


@dataclass(frozen=True)
class WaveField:
    """The components of a seeded wave field: wave vectors k (K, 2) [rad/m], amplitudes (K,) [m],
    angular frequencies omega (K,) [rad/s], phases (K,) [rad]."""

    k: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    @property
    def max_height(self) -> float:
        return float(self.amplitude.sum())

    @property
    def max_slope(self) -> float:
        """An upper bound on |grad h| (sum of a_k |k_k|)."""
        return float((self.amplitude * np.linalg.norm(self.k, axis=1)).sum())


def make_wave_field(spec: WaveSpec, *, seed: int) -> WaveField:
    """The components for `spec`, drawn from `seed` (deterministic).

    Wavelengths spread log-uniformly over a factor 0.5..2 of the base; amplitudes fall as the
    wavelength (constant steepness a |k|, the saturated range of a wind sea), normalised so they
    sum to spec.amplitude_m; directions within +-spread_rad of the wind.
    """
    rng = np.random.default_rng([int(seed), 0x57A7E])
    n = max(int(spec.n_waves), 1)
    if spec.amplitude_m == 0.0 or spec.frequency_per_m == 0.0:
        z = np.zeros(0)
        return WaveField(np.zeros((0, 2)), z, z, z)
    w = np.asarray(spec.wind_dir, np.float64)
    base_angle = float(np.arctan2(w[1], w[0]))
    scale = np.exp(rng.uniform(np.log(0.5), np.log(2.0), n))
    scale[0] = 1.0  # the dominant wave sits at the base frequency, along the wind
    angle = base_angle + rng.uniform(-spec.spread_rad, spec.spread_rad, n)
    angle[0] = base_angle
    kmag = 2.0 * np.pi * spec.frequency_per_m * scale
    k = np.stack([np.cos(angle), np.sin(angle)], 1) * kmag[:, None]
    amp = 1.0 / kmag
    amp = amp / amp.sum() * spec.amplitude_m
    omega = np.sqrt(GRAVITY * kmag)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    return WaveField(k, amp, omega, phase)


def height(field: WaveField, xy: np.ndarray, t: float) -> np.ndarray:
    """h at plane coordinates xy (N, 2) [m] and time t [s] -> (N,) float64 metres."""
    if len(field.amplitude) == 0:
        return np.zeros(len(xy))
    arg = np.asarray(xy, np.float64) @ field.k.T - field.omega * t + field.phase
    return np.sin(arg) @ field.amplitude


def height_and_gradient(field: WaveField, xy: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """h (N,) and its analytic gradient dh/dxy (N, 2) at xy (N, 2), time t."""
    xy = np.asarray(xy, np.float64)
    if len(field.amplitude) == 0:
        return np.zeros(len(xy)), np.zeros((len(xy), 2))
    arg = xy @ field.k.T - field.omega * t + field.phase
    h = np.sin(arg) @ field.amplitude
    grad = (np.cos(arg) * field.amplitude) @ field.k
    return h, grad


def normals_from_gradient(grad: np.ndarray, e1: np.ndarray, e2: np.ndarray, n: np.ndarray) -> np.ndarray:
    """World unit normals of the surface height = level + h over the plane frame (e1, e2, n):
    n_world ~ n - h_x e1 - h_y e2. grad (N, 2) -> (N, 3) float32, on the side of n."""
    v = np.einsum("ij,jk->ik", np.asarray(grad, np.float32), -np.stack([e1, e2]).astype(np.float32)) + n.astype(np.float32)
    return v / np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]


# --- rays against the surface --------------------------------------------------------------
# A ray whose component along the plane normal is below this is parallel to the water: it never
# crosses the mean plane (its height stays constant), so it is given no crossing.
PARALLEL_DN = 1e-9
NEWTON_STEPS = 6
# At most this many uniform scan samples per ray over its slab; a ray whose slab needs more
# (grazing incidence) is marched with safe steps instead (`safe_step`).
MAX_SCAN = 32
# The safe-step march takes steps of at least slab / MAX_MARCH (so at most MAX_MARCH of them). The
# bound on what it can miss: a step of length delta from a sample with residual >= 0 to one with
# residual > 0 can only skip a dip of the ray below the surface shallower than C delta^2 / 8
# (|g''| <= C = sum_j a_j (k_j . d)^2). 5 cm waves at 0.8 /m (|k| up to 7.6 rad/m, C <= 2.9 /m)
# seen at slope 0.001 (a 100 m slab, delta = 2.4 cm): dips shallower than 0.2 mm. At 1024 steps
# a 2 mm dip was missed for a crossing 2 m later.
MAX_MARCH = 4096
# Newton/bisection iterations for marched rays: their bracket can be metres long and the residual's
# slope small, so the default NEWTON_STEPS may stop short (each stops at NEWTON_TOL_M anyway).
GRAZING_NEWTON_STEPS = 40
# Newton stops once the residual is below this (metres): below the float32 resolution of a hit
# point tens of metres away (~4e-6 m at 50 m).
NEWTON_TOL_M = 1e-6


def intersect_numpy(field: WaveField, o_xy: np.ndarray, o_h: np.ndarray, d_xy: np.ndarray, d_h: np.ndarray,
                    t: float, *, steps: int = NEWTON_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Where rays first cross the surface height = h(xy, t) (heights relative to the mean level).

    o_xy (N, 2), o_h (N,): ray origins in the plane frame; d_xy (N, 2), d_h (N,): unit directions
    in that frame. A ray starting above the surface can only meet it going down (d_h < 0), one
    starting below only going up. The crossing lies in the slab |height| <= max_height: the
    slab's faces bracket it; the bracket is scanned at a quarter of the shortest wavelength (at
    most MAX_SCAN samples) for its first sign change, which is then refined by safeguarded Newton
    (a step leaving the bracket is replaced by bisection). Closed form for calm water.
    -> (s (N,) float64 distance along the ray, inf where there is no crossing; from_above (N,) bool).
    Plain numpy over (N, K) arrays: the reference for the fused kernel `intersect`.
    """
    o_h = np.asarray(o_h, np.float64)
    d_h = np.asarray(d_h, np.float64)
    n = len(o_h)
    a = field.max_height
    h0 = height(field, o_xy, t) if a > 0 else np.zeros(n)
    from_above = o_h >= h0
    # Rays parallel to the plane (|d_h| tiny) or moving away from the surface: no crossing.
    toward = np.where(from_above, d_h < -PARALLEL_DN, d_h > PARALLEL_DN)
    s = np.full(n, np.inf)
    idx = np.flatnonzero(toward)
    if len(idx) == 0:
        return s, from_above
    oh, dh = o_h[idx], d_h[idx]
    if a == 0.0:  # calm water: the plane, in closed form
        s[idx] = -oh / dh
        return s, from_above
    up = from_above[idx]
    # Slab faces along the ray: where height = +a and -a (ordered by the direction of travel).
    s_top, s_bot = (a - oh) / dh, (-a - oh) / dh
    lo = np.maximum(np.where(up, s_top, s_bot), 0.0)
    hi = np.where(up, s_bot, s_top)
    oxy, dxy = np.asarray(o_xy, np.float64)[idx], np.asarray(d_xy, np.float64)[idx]
    sign = np.where(up, 1.0, -1.0)  # residual g = sign (height - h) is >= 0 at lo, <= 0 at hi

    def resid(x):
        return sign * (oh + x * dh - height(field, oxy + x[:, None] * dxy, t))

    # Grazing rays (the uniform scan would need more than MAX_SCAN samples): the safe-step march,
    # ray by ray (it is rare, and this is the reference).
    grazing = hi - lo > MAX_SCAN * scan_step(field)
    n_steps = np.where(grazing, max(int(steps), GRAZING_NEWTON_STEPS), int(steps))
    lo_g, hi_g = lo.copy(), hi.copy()
    for i in np.flatnonzero(grazing):
        lo_g[i], hi_g[i] = _march_safe(field, oxy[i], oh[i], dxy[i], dh[i], sign[i], lo[i], hi[i], t)
    # Scan for the first sign change: samples closer than a quarter wavelength cannot step over
    # a whole crest, so the bracket holds the first crossing.
    n_scan = np.where(grazing, 1, np.clip(np.ceil((hi - lo) / scan_step(field)), 1, MAX_SCAN)).astype(np.int64)
    step = (hi - lo) / n_scan
    found = np.zeros(len(idx), bool)
    a_ = lo.copy()
    lo0 = lo.copy()
    # (the last sample would be the slab's far face, where the residual is <= 0 by construction)
    for q in range(1, MAX_SCAN):
        live = ~found & (q < n_scan)
        if not live.any():
            break
        b = lo0 + q * step
        gb = resid(b)
        hit = live & (gb <= 0)
        hi = np.where(hit, b, hi)
        found |= hit
        a_ = np.where(live & ~hit, b, a_)
    lo = a_  # the last sample with a positive residual
    lo, hi = np.where(grazing, lo_g, lo), np.where(grazing, hi_g, hi)
    x = np.clip(-oh / dh, lo, hi)  # start at the mean-plane crossing if it is in the bracket
    done = np.zeros(len(idx), bool)
    for it in range(int(n_steps.max(initial=0))):
        done |= it >= n_steps
        hh, grad = height_and_gradient(field, oxy + x[:, None] * dxy, t)
        g = sign * (oh + x * dh - hh)
        dg = sign * (dh - np.einsum("ij,ij->i", grad, dxy))
        lo = np.where(g > 0, x, lo)
        hi = np.where(g <= 0, x, hi)
        done |= np.abs(g) < NEWTON_TOL_M
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = x - g / dg
        ok = np.isfinite(newton) & (newton >= lo) & (newton <= hi)
        x = np.where(done, x, np.where(ok, newton, 0.5 * (lo + hi)))
    s[idx] = x
    return s, from_above


def safe_step(g: float, q: float, c2: float) -> float:
    """How far a ray can go from a sample with residual g >= 0 and slope q before the residual
    can reach 0, given |g''| <= c2: the first root of the lower bound g + q x - c2 x^2 / 2."""
    return (q + np.sqrt(q * q + 2.0 * c2 * g)) / c2


def _march_safe(field: WaveField, oxy, oh: float, dxy, dh: float, sign: float, lo: float, hi: float,
                t: float) -> tuple[float, float]:
    """The grazing-incidence march of one ray over its slab [lo, hi]: steps of `safe_step`, at
    least (hi - lo) / MAX_MARCH. -> the bracket (last sample with residual > 0, first <= 0)."""
    be = field.k @ np.asarray(dxy, np.float64)  # phase per metre along the ray, (K,)
    c2 = float(np.sum(field.amplitude * be * be))
    dmin = (hi - lo) / MAX_MARCH
    x, last = lo, lo
    for _ in range(MAX_MARCH + 1):
        hh, grad = height_and_gradient(field, (oxy + x * dxy)[None], t)
        g = sign * (oh + x * dh - hh[0])
        if g <= 0:
            return last, x
        last = x
        q = sign * (dh - float(grad[0] @ dxy))
        # c2 = 0: the waves are constant along the ray, the residual linear: one crossing
        x = x + (max(safe_step(g, q, c2), dmin) if c2 > 0 else hi - lo)
        if x >= hi:
            break
    return last, hi


def scan_step(field: WaveField) -> float:
    """A quarter of the shortest component wavelength (metres)."""
    return 0.25 * 2.0 * np.pi / float(np.linalg.norm(field.k, axis=1).max())


def intersect_reference(field: WaveField, o_xy, o_h, d_xy, d_h, t: float, *, s_max: float = 100.0,
                        n_march: int = 20000) -> np.ndarray:
    """Reference: march each ray in n_march equal steps up to s_max, take the first sign change of
    the residual, and bisect it to float64 precision. (N,) float64, inf where none."""
    o_h, d_h = np.asarray(o_h, np.float64), np.asarray(d_h, np.float64)
    o_xy, d_xy = np.asarray(o_xy, np.float64), np.asarray(d_xy, np.float64)
    out = np.full(len(o_h), np.inf)
    ss = np.linspace(0.0, s_max, n_march + 1)
    for i in range(len(o_h)):
        p = o_xy[i] + ss[:, None] * d_xy[i]
        g = o_h[i] + ss * d_h[i] - height(field, p, t)
        ch = np.flatnonzero(np.sign(g[1:]) != np.sign(g[:-1]))
        if len(ch) == 0:
            continue
        a, b = ss[ch[0]], ss[ch[0] + 1]
        ga = g[ch[0]]
        for _ in range(60):
            m = 0.5 * (a + b)
            gm = o_h[i] + m * d_h[i] - height(field, (o_xy[i] + m * d_xy[i])[None], t)[0]
            if np.sign(gm) == np.sign(ga):
                a, ga = m, gm
            else:
                b = m
        out[i] = 0.5 * (a + b)
    return out


# --- the fused kernels (numba, in wave_kernels): same arithmetic per ray, no (N, K) temporaries --
def intersect(field: WaveField, o_xy: np.ndarray, o_h: np.ndarray, d_xy: np.ndarray, d_h: np.ndarray,
              t: float, *, steps: int = NEWTON_STEPS, with_gradient: bool = False):
    """`intersect_numpy` as one fused numba kernel over the rays (both cores): same arguments and
    results, to float32 rounding of the phases along the ray (the kernel's precision boundary).
    with_gradient: also return dh/dxy (N, 2) at each crossing (0 where none), for the normals."""
    from .wave_kernels import isect

    n = len(o_h)
    s = np.empty(n)
    above = np.empty(n, np.bool_)
    grad = np.empty((n, 2))
    f64 = lambda x: np.ascontiguousarray(x, np.float64)  # noqa: E731
    a = float(field.max_height)
    step = scan_step(field) if a > 0 else 1.0
    o_xy = np.reshape(o_xy, (-1, 2))
    if n and np.all(o_xy == o_xy[0]):  # one camera centre: the height under it once
        h0 = np.broadcast_to(height(field, o_xy[:1], t), (n,))
    else:
        h0 = height_and_gradient_fast(field, o_xy, t)[0]
    isect(f64(field.k.reshape(-1, 2)), f64(field.amplitude), f64(field.omega), f64(field.phase),
          f64(o_xy), f64(o_h), f64(h0), f64(np.reshape(d_xy, (-1, 2))), f64(d_h),
          float(t), int(steps), a, float(step), s, above, grad)
    return (s, above, grad) if with_gradient else (s, above)


def height_and_gradient_fast(field: WaveField, xy: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """`height_and_gradient` as a fused numba kernel (the numpy version is its reference)."""
    from .wave_kernels import hgrad

    xy = np.ascontiguousarray(np.reshape(xy, (-1, 2)), np.float64)
    h = np.empty(len(xy))
    g = np.empty((len(xy), 2))
    hgrad(np.ascontiguousarray(field.k.reshape(-1, 2), np.float64), np.ascontiguousarray(field.amplitude, np.float64),
          np.ascontiguousarray(field.omega, np.float64), np.ascontiguousarray(field.phase, np.float64), xy, float(t), h, g)
    return h, g
