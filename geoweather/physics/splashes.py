"""Rain meeting surfaces: splashes where drops land and ripples on standing water, as pure
functions of (seed, t) over counter-based random numbers (`particles.uniforms`): a frame
rendered alone shows the same splashes and ripples as inside its sequence.

Splash sites. A site is busy for one lifetime at a time: site i has a phase phi_i in [0, life),
and its epoch j = floor((t - phi_i) / life) picks where its current splash lands (uniforms
keyed by (i, j)). n sites over an area A give n / life splashes a second, so n = flux * A * life
(`rain_number_flux`) matches the rain. Positions tile the plane with the period of the area
(like the falling particles), so an area that follows the camera selects one period of them.

Ripples. The water is cut into square cells; each cell holds `slots` ripple sites that start a
ring every `life` seconds at a position keyed by (cell, slot, epoch). A ring of radius c * age
is a damped wavelet of height h(s) = A exp(-(s/w)^2) sin(k s), s = distance - c * age; the
water's normal is tilted by -grad h. A ring stays within its cell's neighbours (c * life <=
cell), so each point sums the 3 x 3 cells around it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..config import ConfigError, check_positive, set_frozen
from ..jit import numba
from .particles import _stream_key, uniforms

_EPOCH_OFFSET = 1 << 31
"""Epochs (negative for t < 0) are shifted to non-negative counters."""
_SITE_BITS = 24
"""A counter is epoch << 24 | site: up to 16.7 M sites."""
GRAVITY_M_S2 = 9.81


def _epoch_keys(site: np.ndarray, epoch: np.ndarray) -> np.ndarray:
    return ((epoch.astype(np.int64) + _EPOCH_OFFSET).astype(np.uint64) << np.uint64(_SITE_BITS)) | site.astype(np.uint64)


@dataclass(frozen=True)
class SplashEvents:
    """The splashes alive at time t. uv: (M, 2) plane coordinates, metres, in [lo, lo + size);
    age: (M,) seconds in [0, life); u: (M, k) further uniforms per splash (its droplets)."""

    uv: np.ndarray
    age: np.ndarray
    u: np.ndarray


def splash_events(seed: int, t: float, *, n_sites: int, lo, size, life_s: float, n_uniforms: int) -> SplashEvents:
    """Every site's current splash at time t (each site always has one: busy one lifetime at a
    time). lo, size: (2,) the area's corner and size in plane coordinates."""
    if n_sites <= 0:
        return SplashEvents(np.zeros((0, 2)), np.zeros(0), np.zeros((0, n_uniforms)))
    if n_sites >= 1 << _SITE_BITS:
        raise ValueError(f"splash sites: {n_sites} exceed {1 << _SITE_BITS}")
    site = np.arange(n_sites)
    phase = uniforms(seed, site, 1, stream="splash-phase")[:, 0] * life_s
    epoch = np.floor((t - phase) / life_s)
    age = t - phase - epoch * life_s
    u = uniforms(seed, _epoch_keys(site, epoch), 2 + n_uniforms, stream="splash")
    lo = np.asarray(lo, np.float64)
    size = np.asarray(size, np.float64)
    uv = lo + np.mod(u[:, :2] * size - lo, size)
    return SplashEvents(uv, np.clip(age, 0.0, life_s), u[:, 2:])


@dataclass(frozen=True)
class RippleField:
    """Ripples on standing water, rings of `wavelength_m` expanding at `speed_m_s` for
    `life_s`; `slots` rings per `cell_m` cell at once; `slope` the peak slope of a fresh ring."""

    cell_m: float = 0.15
    life_s: float = 0.6
    speed_m_s: float = 0.25
    wavelength_m: float = 0.02
    slope: float = 0.12
    slots: int = 1
    profile_samples: int = 4096
    """The ring's slope profile (a function of the distance to its crest only, over the wavelet's
    +-3 wavelengths) tabulated at this many points and read by linear interpolation instead of
    an exp, a sin and a cos per ring per point; 0: evaluated exactly (the reference;
    `Rain.ripple_profile_samples` renders it). The bound: linear interpolation errs by at most
    h^2/8 |f''| per ring, h = 6 w / (samples - 1), falling as samples^-2: at 4096 <= 8.5e-5
    degrees of normal per ring, about 1.4e-4 where 4 slots' rings overlap, unfiltered (the
    puddles; a pixel's filter only lowers it: 6e-5 on the demo frame's water, bench rows
    flood/ripple_profile/*, which also show 256 and 1024 samples). At a cost that does not grow
    with them, 2-6x less than the exact sum's (loaded; the ratio depends on the points): 4096
    (a 32 KB table) buys an error no pixel shows for nothing."""

    def __post_init__(self) -> None:
        check_positive("ripples.wavelength_m", self.wavelength_m)
        if self.speed_m_s * self.life_s > self.cell_m:
            raise ValueError("ripples: a ring must stay within its neighbour cells (speed * life <= cell)")
        set_frozen(self, "profile_samples", check_profile_samples("ripples.profile_samples", self.profile_samples))


PROFILE_SAMPLES_MAX = 1 << 20
"""The most `RippleField.profile_samples` (an 8 MB table; 4096 already errs by 1e-4 degrees)."""


def check_profile_samples(where: str, value) -> int:
    """`RippleField.profile_samples`: an integer, 0 (exact) or 2..`PROFILE_SAMPLES_MAX`. A float
    is refused here; a config (`Rain.ripple_profile_samples`) has turned an integral one, a
    TOML's 4096.0, into its integer before (`config.typed`)."""
    if (isinstance(value, bool) or not isinstance(value, (int, np.integer))
            or not (value == 0 or 2 <= value <= PROFILE_SAMPLES_MAX)):
        raise ConfigError(f"{where}: must be an integer, 0 (the exact rings) or 2..{PROFILE_SAMPLES_MAX}, got {value!r}")
    return int(value)


def ripples_for_rate(flux_per_m2_s: float, *, max_slots: int = 4,
                     profile_samples: int = RippleField.profile_samples) -> RippleField | None:
    """A ripple field whose rings start at the rain's impact rate (up to `max_slots` per cell:
    past that the water is a chop of overlapping rings and more add nothing visible).
    flux: drops a square metre a second; 0: no ripples (None). profile_samples: its
    `RippleField.profile_samples` (0: the exact rings)."""
    if not flux_per_m2_s > 0:
        return None
    base = RippleField()
    per_cell = flux_per_m2_s * base.cell_m**2 * base.life_s
    return RippleField(slots=int(min(max(1, math.ceil(per_cell)), max_slots)), profile_samples=profile_samples)


def _pack(cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """An exact, sortable int64 key of a cell (|index| < 2^31)."""
    return (cx.astype(np.int64) << 32) + (cy.astype(np.int64) + (1 << 31))


def _unpack(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # key = cx 2^32 + (cy + 2^31) with the low part in [0, 2^32): an arithmetic shift and a mask
    return key >> 32, (key & 0xFFFFFFFF) - (1 << 31)


def _cell_id(cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    return ((cx & 0xFFF) << 12) | (cy & 0xFFF)  # cells repeat every 4096 cells (614 m at 15 cm)


RIPPLE_MIN_RESPONSE = 1e-3
"""Rings seen through a pixel footprint that leaves less than this of their slope are not
evaluated (`ripple_filter`): they are below what the pixel can show."""


def ripple_filter(footprint_m: np.ndarray | None, field: RippleField) -> np.ndarray | None:
    """How much of a ring's slope a pixel of footprint `footprint_m` (N,) metres on the water
    shows: the pixel's box filter (variance footprint^2 / 12) as a Gaussian, at the rings'
    wavenumber k = 2 pi / wavelength: exp(-(k sigma)^2 / 2). A 2 cm ring keeps 66 % through a
    1 cm footprint, 19 % through 2 cm, 0.1 % through 4 cm: finer rings than the pixel would
    alias into noise, as a real lens averages them away. None: no filter (1)."""
    if footprint_m is None:
        return None
    k = 2 * math.pi / field.wavelength_m
    return np.exp(-0.5 * k * k * np.asarray(footprint_m, np.float64) ** 2 / 12.0)


def ripple_slopes(uv: np.ndarray, t: float, seed: int, field: RippleField,
                  footprint_m: np.ndarray | None = None) -> np.ndarray:
    """Gradient of the ripple height at plane points uv (N, 2), metres -> (N, 2) float64 (the
    water's normal becomes normalize(up - g_1 e1 - g_2 e2)), seen through pixels of footprint
    footprint_m (N,) metres (`ripple_filter`; None: points, unfiltered). One parallel numba
    pass, each point drawing the rings of its 3 x 3 cells from the counter-based numbers itself
    (a flood's water fills half a frame); `ripple_slopes_reference` is the numpy definition."""
    return ripple_slopes_filtered(uv, t, seed, field, ripple_filter(footprint_m, field))


def ripple_slopes_filtered(uv: np.ndarray, t: float, seed: int, field: RippleField, gain: np.ndarray | None) -> np.ndarray:
    """`ripple_slopes` with the pixels' `ripple_filter` already evaluated: gain (N,) (None: 1)."""
    uv = np.ascontiguousarray(uv, np.float64).reshape(-1, 2)
    out = np.zeros_like(uv)
    if len(uv):
        _ripple_kernel(uv, np.ones(len(uv)) if gain is None else np.ascontiguousarray(gain, np.float64), float(t),
                       _stream_key(seed, "ripple-phase"), _stream_key(seed, "ripple"), float(field.cell_m),
                       float(field.life_s), float(field.speed_m_s), float(field.wavelength_m), float(field.slope),
                       int(field.slots), RIPPLE_MIN_RESPONSE, ring_profile(field.wavelength_m, field.profile_samples), out)
    return out


def ring_profile_exact(sd: np.ndarray, wavelength_m: float) -> np.ndarray:
    """d/ds of a ring's unit-amplitude height exp(-(s/w)^2) sin(k s) at s = sd (the distance
    to its crest), k = 2 pi / w: the slope profile every ring shares."""
    w = wavelength_m
    k = 2 * math.pi / w
    return np.exp(-(sd / w) ** 2) * (k * np.cos(k * sd) - 2 * sd / (w * w) * np.sin(k * sd))


@lru_cache(maxsize=16)
def ring_profile(wavelength_m: float, samples: int) -> np.ndarray:
    """`ring_profile_exact` at `samples` evenly spaced s over [-3 w, 3 w] (read-only; the
    kernel interpolates it linearly); samples 0: an empty table, the kernel evaluates exactly."""
    if samples == 0:
        table = np.zeros(0)
    else:
        table = ring_profile_exact(np.linspace(-3 * wavelength_m, 3 * wavelength_m, samples), wavelength_m)
    table.setflags(write=False)
    return table


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@numba.njit(cache=True)
def _uniform(key, counter):
    """`particles.uniforms` of one counter (SplitMix64's output function, keyed)."""
    z = key + (counter + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 2.0**53)


@numba.njit(cache=True)
def _ring(key_phase, key_ring, cx, cy, slot, slots, t, life, cell_m):
    """Centre (x, y) and age of the current ring of (cell, slot) at time t."""
    cid = ((cx & 0xFFF) << 12) | (cy & 0xFFF)  # `_cell_id`
    site = np.uint64(cid * slots + slot)
    phase = _uniform(key_phase, site) * life
    epoch = math.floor((t - phase) / life)
    age = t - phase - epoch * life
    ek = (np.uint64(np.int64(epoch) + _EPOCH_OFFSET) << np.uint64(_SITE_BITS)) | site  # `_epoch_keys`
    ux = _uniform(key_ring, ek * np.uint64(2))
    uy = _uniform(key_ring, ek * np.uint64(2) + np.uint64(1))
    return (cx + ux) * cell_m, (cy + uy) * cell_m, age


_UV_CELLS_MAX = 2.0**62
"""A point more cells than this from the origin (or not finite) shows no rings: its cell index
would overflow int64 (`_shown`)."""


@numba.njit(inline="always")
def _shown(g, x, y, cell_m, min_gain):
    """Whether the point (x, y) of gain g reads rings: g >= min_gain (a NaN gain: no) and a
    finite uv whose cell index fits (|uv| / cell < 2^62; NaN and inf fail the comparison)."""
    return g >= min_gain and abs(x / cell_m) < _UV_CELLS_MAX and abs(y / cell_m) < _UV_CELLS_MAX


@numba.njit(inline="always")
def _ring_dh(sd, k, amp, w, profile, scale):
    """A fresh ring's slope at sd from its crest, |sd| < 3 w (times its fade by the caller, in
    the reference's order of operations): `profile` empty: exact, else read from `ring_profile`
    by linear interpolation (j in [0, n - 2]: sd + 3 w >= 0 in the band, and the clamp below 0
    costs nothing). One scalar for both kernel passes (a tuple back per ring doubled the table's)."""
    if profile.shape[0] == 0:
        return amp * math.exp(-(sd / w) ** 2) * (k * math.cos(k * sd) - 2 * sd / (w * w) * math.sin(k * sd))
    u = (sd + 3 * w) * scale
    j = min(max(np.int64(u), 0), profile.shape[0] - 2)
    return amp * (profile[j] + (profile[j + 1] - profile[j]) * (u - j))


@numba.njit(parallel=True, cache=True)
def _ripple_kernel(uv, gain, t, key_phase, key_ring, cell_m, life, speed, w, slope, slots, min_gain, profile, out):
    k = 2 * math.pi / w
    amp = slope / k
    scale = (profile.shape[0] - 1) / (6 * w)
    n = uv.shape[0]
    # the rings of every cell the shown points read, once each, in a table over their cells'
    # bounding box (points finer than their pixel read none)
    lo_x, lo_y, hi_x, hi_y = np.int64(2**62), np.int64(2**62), -np.int64(2**62), -np.int64(2**62)
    shown = 0
    for i in range(n):
        if _shown(gain[i], uv[i, 0], uv[i, 1], cell_m, min_gain):
            cx, cy = np.int64(math.floor(uv[i, 0] / cell_m)), np.int64(math.floor(uv[i, 1] / cell_m))
            lo_x, lo_y, hi_x, hi_y = min(lo_x, cx - 1), min(lo_y, cy - 1), max(hi_x, cx + 1), max(hi_y, cy + 1)
            shown += 1
    if shown == 0:
        return
    # the box's size in floats: points 2^62 cells apart would overflow int64
    table = (float(hi_x) - float(lo_x) + 1.0) * (float(hi_y) - float(lo_y) + 1.0) <= 4 * 9 * shown
    # else the points are sparse over a wide box: draw per point
    nx, ny = (hi_x - lo_x + 1, hi_y - lo_y + 1) if table else (0, 0)
    # per ring: centre x, y, radius, fade, its band's outer and inner squared radius (the inner
    # one a hair inside, so a skipped point lies outside the band after any rounding)
    rings = np.empty((ny, nx, slots, 6))
    if table:
        # only the cells next to a shown point's own: the box of a frame's water (or of the
        # anti-aliasing's scattered sub-samples) is mostly cells no point reads
        own = np.zeros((ny, nx), np.bool_)
        for i in range(n):
            if _shown(gain[i], uv[i, 0], uv[i, 1], cell_m, min_gain):
                own[np.int64(math.floor(uv[i, 1] / cell_m)) - lo_y, np.int64(math.floor(uv[i, 0] / cell_m)) - lo_x] = True
        for jy in numba.prange(ny):
            for jx in range(nx):
                read = False
                for ey in range(max(jy - 1, 0), min(jy + 2, ny)):
                    for ex in range(max(jx - 1, 0), min(jx + 2, nx)):
                        read = read or own[ey, ex]
                if not read:
                    continue  # left unset: no point reads it
                for slot in range(slots):
                    x0, y0, a = _ring(key_phase, key_ring, lo_x + jx, lo_y + jy, slot, slots, t, life, cell_m)
                    outer = speed * a + 3 * w
                    inner = speed * a - 3.000001 * w
                    rings[jy, jx, slot, 0], rings[jy, jx, slot, 1] = x0, y0
                    rings[jy, jx, slot, 2], rings[jy, jx, slot, 3] = speed * a, (1.0 - a / life) ** 2
                    rings[jy, jx, slot, 4] = outer * outer
                    rings[jy, jx, slot, 5] = inner * inner if inner > 0 else -1.0
    if table:
        _slopes_from_table(uv, gain, rings, lo_x, lo_y, cell_m, slots, k, amp, w, min_gain, profile, scale, out)
        return
    for i in numba.prange(n):
        if not _shown(gain[i], uv[i, 0], uv[i, 1], cell_m, min_gain):
            continue  # finer than the pixel, a NaN gain or a uv off the cells: nothing it can show
        x, y = uv[i, 0], uv[i, 1]
        cx0 = np.int64(math.floor(x / cell_m))
        cy0 = np.int64(math.floor(y / cell_m))
        gx, gy = 0.0, 0.0
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                for slot in range(slots):
                    x0, y0, age = _ring(key_phase, key_ring, cx0 + dx, cy0 + dy, slot, slots, t, life, cell_m)
                    ddx = x - x0
                    ddy = y - y0
                    r2 = ddx * ddx + ddy * ddy
                    outer = speed * age + 3 * w
                    if r2 >= outer * outer:
                        continue  # outside the ring's band (the common case): no square root
                    rho = math.sqrt(r2)
                    sd = rho - speed * age
                    if abs(sd) < 3 * w and rho > 1e-9:
                        dh = _ring_dh(sd, k, amp, w, profile, scale) * (1.0 - age / life) ** 2
                        gx += dh / rho * ddx
                        gy += dh / rho * ddy
        out[i, 0] = gx * gain[i]
        out[i, 1] = gy * gain[i]


@numba.njit(parallel=True, cache=True)
def _slopes_from_table(uv, gain, rings, lo_x, lo_y, cell_m, slots, k, amp, w, min_gain, profile, scale, out):
    """`_ripple_kernel`'s per-point sum over the 3 x 3 cells' rings read from its ring table."""
    for i in numba.prange(uv.shape[0]):
        if not _shown(gain[i], uv[i, 0], uv[i, 1], cell_m, min_gain):
            continue  # finer than the pixel, a NaN gain or a uv off the cells: nothing it can show
        x, y = uv[i, 0], uv[i, 1]
        jy0 = np.int64(math.floor(y / cell_m)) - lo_y
        jx0 = np.int64(math.floor(x / cell_m)) - lo_x
        gx, gy = 0.0, 0.0
        for jy in range(jy0 - 1, jy0 + 2):
            for jx in range(jx0 - 1, jx0 + 2):
                for slot in range(slots):
                    ddx = x - rings[jy, jx, slot, 0]
                    ddy = y - rings[jy, jx, slot, 1]
                    r2 = ddx * ddx + ddy * ddy
                    if r2 >= rings[jy, jx, slot, 4] or r2 <= rings[jy, jx, slot, 5]:
                        continue  # outside the ring's band (the common case): no square root
                    rho = math.sqrt(r2)
                    sd = rho - rings[jy, jx, slot, 2]
                    if abs(sd) < 3 * w and rho > 1e-9:
                        dh = _ring_dh(sd, k, amp, w, profile, scale) * rings[jy, jx, slot, 3]
                        gx += dh / rho * ddx
                        gy += dh / rho * ddy
        out[i, 0] = gx * gain[i]
        out[i, 1] = gy * gain[i]


def ripple_slopes_reference(uv: np.ndarray, t: float, seed: int, field: RippleField,
                            footprint_m: np.ndarray | None = None) -> np.ndarray:
    """`ripple_slopes` in numpy: each ring's centre and age drawn once per cell the points
    touch, then gathered, then filtered by the footprint. Its definition, on points within 2^31
    cells of the origin (`_pack`'s keys; 3.2e8 m at 15 cm cells): past that they wrap and it
    disagrees with the kernel, which reads rings out to 2^62 cells. Non-finite points and
    those past 2^62 cells get a zero row in both."""
    grad = _ripple_slopes_points(uv, t, seed, field)
    gain = ripple_filter(footprint_m, field)
    if gain is None:
        return grad
    return grad * np.where(gain >= RIPPLE_MIN_RESPONSE, gain, 0.0)[:, None]  # a NaN gain shows nothing


def _ripple_slopes_points(uv: np.ndarray, t: float, seed: int, field: RippleField) -> np.ndarray:
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    grad = np.zeros_like(uv)
    with np.errstate(invalid="ignore", over="ignore"):
        on = (np.abs(uv / field.cell_m) < _UV_CELLS_MAX).all(1)  # non-finite or off the cells: no rings
    if not on.all():
        grad[on] = _ripple_slopes_points(uv[on], t, seed, field)
        return grad
    if len(uv) == 0:
        return grad
    c = np.floor(uv / field.cell_m).astype(np.int64)
    k = 2 * math.pi / field.wavelength_m
    w = field.wavelength_m
    amp = field.slope / k
    offsets = [(dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    # the cells any point reads, once each
    base = np.unique(_pack(c[:, 0], c[:, 1]))  # the points' own cells, then their neighbours
    bx, by = _unpack(base)
    packed = np.unique(np.concatenate([_pack(bx + o[0], by + o[1]) for o in offsets]))
    cells = np.stack(_unpack(packed), 1)
    ids = packed
    sites = (_cell_id(cells[:, 0], cells[:, 1])[:, None] * field.slots + np.arange(field.slots)[None, :]).reshape(-1)
    phase = uniforms(seed, sites, 1, stream="ripple-phase")[:, 0] * field.life_s
    epoch = np.floor((t - phase) / field.life_s)
    age = (t - phase - epoch * field.life_s).reshape(-1, field.slots)
    u = uniforms(seed, _epoch_keys(sites, epoch), 2, stream="ripple").reshape(-1, field.slots, 2)
    centres = (cells[:, None, :] + u) * field.cell_m  # (C, slots, 2)
    radius = field.speed_m_s * age
    fade = (1.0 - age / field.life_s) ** 2
    for o in offsets:
        j = np.searchsorted(ids, _pack(c[:, 0] + o[0], c[:, 1] + o[1]))
        for slot in range(field.slots):
            d = uv - centres[j, slot]
            rho = np.sqrt((d * d).sum(1))
            sd = rho - radius[j, slot]
            near = (np.abs(sd) < 3 * w) & (rho > 1e-9)
            if not near.any():
                continue
            n = np.flatnonzero(near)
            sn = sd[n]
            dh = amp * np.exp(-(sn / w) ** 2) * (k * np.cos(k * sn) - 2 * sn / (w * w) * np.sin(k * sn)) * fade[j[n], slot]
            grad[n] += (dh / rho[n])[:, None] * d[n]
    return grad
