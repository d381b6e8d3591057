"""Falling particles (rain drops, snow flakes): every particle's state is a pure function of
(seed, index, t), so any frame renders alone and equals the same frame of a sequence.

A population is the per-particle constants (where in the box it starts, its fall velocity, its
size, its turbulence), drawn from counter-based random numbers keyed by (seed, index); its state
at time t is a closed-form motion (drift + sum of sinusoids) wrapped into a spawn box. The field
of particles is periodic with the box's size, so a box that follows the camera selects one
period of it: particles move continuously in the world and jump only when they wrap.

Physics: Marshall & Palmer (1948) drop sizes, N(D) = N0 exp(-Lambda D), N0 = 8000 m^-3 mm^-1,
Lambda = 4.1 R^-0.21 mm^-1 (R in mm/h); fall speed at terminal velocity, Atlas, Srivastava &
Sekhon (1973) fit to Gunn & Kinzer (1949): v(D) = 9.65 - 10.3 exp(-0.6 D) m/s, D in mm.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from ..config import ConfigError, check_finite, check_positive, check_vector
from ..jit import numba
from ..conventions import WORLD_UP

# --- counter-based randomness ----------------------------------------------------------------
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


def _stream_key(seed: int, stream: str) -> np.uint64:
    """A 64-bit key for (seed, stream) through numpy's SeedSequence (well-mixed, stable)."""
    tag = int.from_bytes(hashlib.blake2b(stream.encode(), digest_size=4).digest(), "little")
    return np.random.SeedSequence(int(seed), spawn_key=(tag,)).generate_state(1, np.uint64)[0]


def uniforms(seed: int, index: np.ndarray, n: int, *, stream: str) -> np.ndarray:
    """n uniform numbers in [0, 1) for each particle index: a pure function of
    (seed, stream, index), whatever else is asked for. -> (N, n) float64.

    Counter-based (SplitMix64's output function over the counter index * n + j, keyed through
    SeedSequence): no generator state, so particle i's numbers do not depend on the count or on
    which frames or indices were drawn before.
    """
    index = np.asarray(index, dtype=np.uint64).reshape(-1)
    key = _stream_key(seed, stream)
    counter = index[:, None] * np.uint64(n) + np.arange(n, dtype=np.uint64)[None, :]
    with np.errstate(over="ignore"):
        z = key + (counter + np.uint64(1)) * _GOLDEN  # wraps mod 2^64, as intended
        z = (z ^ (z >> np.uint64(30))) * _MIX1
        z = (z ^ (z >> np.uint64(27))) * _MIX2
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 2.0**53)  # top 53 bits


# --- drop sizes and fall speeds ------------------------------------------------------------------
MP_N0_PER_M3_MM = 8000.0
"""Marshall-Palmer intercept N0, m^-3 mm^-1."""
DROP_D_MAX_MM = 6.0
"""Drops above ~6 mm break up (Pruppacher & Klett); the distribution is truncated there."""


def marshall_palmer_slope(rate_mm_h: float) -> float:
    """Lambda = 4.1 R^-0.21, mm^-1, for a rain rate R > 0 in mm/h."""
    r = check_positive("rate_mm_h", rate_mm_h)
    return 4.1 * r**-0.21


def marshall_palmer_density(rate_mm_h: float, *, d_min_mm: float = 0.0, d_max_mm: float = math.inf) -> float:
    """Drops per cubic metre with diameter in [d_min, d_max]: the integral of N0 exp(-Lambda D).
    A rain rate of 0 has no drops."""
    if check_positive("rate_mm_h", rate_mm_h, allow_zero=True) == 0.0:
        return 0.0  # no rain: Lambda -> infinity, N(D) -> 0 for every D > 0
    lam = marshall_palmer_slope(rate_mm_h)
    return MP_N0_PER_M3_MM / lam * (math.exp(-lam * d_min_mm) - math.exp(-lam * d_max_mm))


def sample_drop_diameters(u: np.ndarray, rate_mm_h: float, *, d_min_mm: float, d_max_mm: float = DROP_D_MAX_MM) -> np.ndarray:
    """Inverse CDF of the Marshall-Palmer distribution truncated to [d_min, d_max].
    u: (N,) uniforms in [0, 1). -> (N,) diameters, mm."""
    lam = marshall_palmer_slope(rate_mm_h)
    # F(D) = (1 - exp(-lam (D - d_min))) / (1 - exp(-lam (d_max - d_min)))
    mass = -math.expm1(-lam * (d_max_mm - d_min_mm))
    return d_min_mm - np.log1p(-np.asarray(u) * mass) / lam


def rain_terminal_velocity(d_mm: np.ndarray) -> np.ndarray:
    """Terminal fall speed of rain drops in still air at sea level, m/s (Atlas et al. 1973).
    The fit goes negative below D ~ 0.1 mm, where drops (drizzle) barely fall: clipped to 0."""
    return np.maximum(9.65 - 10.3 * np.exp(-0.6 * np.asarray(d_mm, dtype=np.float64)), 0.0)


# --- spawn volume ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpawnBox:
    """A world-axis-aligned box, lo: (3,) corner, size: (3,) > 0, metres."""

    lo: tuple[float, float, float]
    size: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", check_vector("SpawnBox.lo", self.lo, 3))
        size = check_vector("SpawnBox.size", self.size, 3)
        for i, s in enumerate(size):
            check_positive(f"SpawnBox.size[{i}]", s)
        object.__setattr__(self, "size", size)

    @property
    def volume_m3(self) -> float:
        return float(np.prod(self.size))


def camera_box(eye: np.ndarray, forward: np.ndarray, *, size_m=(20.0, 20.0, 10.0), ahead_m: float = 7.0,
               lift_m: float = 2.0, up: np.ndarray = WORLD_UP) -> SpawnBox:
    """A box that follows the camera: centred `ahead_m` in front of the eye along the horizontal
    part of the view direction and `lift_m` above it (rain falls from above the frame).
    eye, forward: (3,). A camera looking straight up or down has no horizontal forward: the box
    is then centred over the eye."""
    eye = np.asarray(eye, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    f = np.asarray(forward, dtype=np.float64)
    f_h = f - up * (f @ up)
    n = np.linalg.norm(f_h)
    f_h = f_h / n if n > 1e-6 else np.zeros(3)  # looking along the vertical
    centre = eye + ahead_m * f_h + lift_m * up
    size = np.asarray(size_m, dtype=np.float64)
    return SpawnBox(tuple(centre - size / 2), tuple(size))


# --- populations and their motion ------------------------------------------------------------------
TURBULENCE_TERMS = 3
"""Sinusoids per axis in the flutter of a flake."""
TURBULENCE_OMEGA_RAD_S = (0.6, 2.5)
"""Range of their angular frequencies: flakes sway over seconds, not per frame."""


@dataclass(frozen=True)
class Population:
    """Per-particle constants of N particles.

    home: (N, 3) position in units of the box size, [0, 1); drift: (N, 3) m/s, fall + wind;
    diameter_mm: (N,); turb_amp: (N, K, 3) metres; turb_omega: (N, K) rad/s; turb_phase:
    (N, K, 3) radians.
    """

    home: np.ndarray
    drift: np.ndarray
    diameter_mm: np.ndarray
    turb_amp: np.ndarray
    turb_omega: np.ndarray
    turb_phase: np.ndarray

    def __len__(self) -> int:
        return self.home.shape[0]


@dataclass(frozen=True)
class ParticleState:
    """Particles at one time. positions: (N, 3) float64 world, inside the box; velocities:
    (N, 3) float64 m/s, world."""

    positions: np.ndarray
    velocities: np.ndarray


def _check_count(count: int) -> int:
    if isinstance(count, bool) or int(count) != count or count < 0:
        raise ConfigError(f"count: expected an integer >= 0, got {count!r}")
    return int(count)


def _population(seed, index, fall_speed, diameter_mm, wind, turbulence_m, up) -> Population:
    n = len(index)
    wind = np.asarray(check_vector("wind", wind, 3), dtype=np.float64)
    turbulence_m = check_positive("turbulence_m", turbulence_m, allow_zero=True)
    up = np.asarray(up, dtype=np.float64)
    u = uniforms(seed, index, 3 + 7 * TURBULENCE_TERMS, stream="motion")
    k = TURBULENCE_TERMS
    lo, hi = TURBULENCE_OMEGA_RAD_S
    omega = lo + (hi - lo) * u[:, 3 : 3 + k]
    phase = 2 * np.pi * u[:, 3 + k : 3 + 4 * k].reshape(n, k, 3)
    # amplitudes: random split of turbulence_m among the terms; the vertical flutter is a third
    w = 0.5 + u[:, 3 + 4 * k : 3 + 7 * k].reshape(n, k, 3)
    w = w / np.sqrt((w**2).sum(1, keepdims=True))
    amp = turbulence_m * w * (1.0 - (2.0 / 3.0) * np.abs(up))[None, None, :]
    drift = wind[None, :] - fall_speed[:, None] * up[None, :]
    return Population(u[:, :3], drift, diameter_mm, amp, omega, phase)


def rain_population(seed: int, count: int, *, rate_mm_h: float, wind=(0.0, 0.0, 0.0),
                    d_min_mm: float = 0.5, up=WORLD_UP) -> Population:
    """Rain drops with Marshall-Palmer diameters in [d_min, 6 mm] at terminal velocity, carried
    by the wind (drops take the wind's horizontal speed within a few metres of falling)."""
    index = np.arange(_check_count(count))
    if count == 0:
        return _population(seed, index, np.zeros(0), np.zeros(0), wind, 0.0, up)
    d = sample_drop_diameters(uniforms(seed, index, 1, stream="size")[:, 0], rate_mm_h, d_min_mm=d_min_mm)
    return _population(seed, index, rain_terminal_velocity(d), d, wind, 0.0, up)


def snow_population(seed: int, count: int, *, fall_speed_m_s: float = 1.0, wind=(0.0, 0.0, 0.0),
                    turbulence_m: float = 0.3, diameter_mm=(3.0, 8.0), up=WORLD_UP) -> Population:
    """Snow flakes: fall speeds within +-25% of `fall_speed_m_s` (aggregates fall at about
    1 m/s, Locatelli & Hobbs 1974), diameters uniform in `diameter_mm`, a sway of about
    `turbulence_m` metres horizontally."""
    index = np.arange(_check_count(count))
    v = check_positive("fall_speed_m_s", fall_speed_m_s, allow_zero=True)
    u = uniforms(seed, index, 2, stream="size")
    d_lo, d_hi = (check_positive("diameter_mm", x) for x in diameter_mm)
    return _population(seed, index, v * (0.75 + 0.5 * u[:, 0]), d_lo + (d_hi - d_lo) * u[:, 1],
                       wind, turbulence_m, up)


def particle_state(pop: Population, t: float, box: SpawnBox) -> ParticleState:
    """Where every particle is at time t (seconds), wrapped into `box`, and how it moves.

    position = home * size + drift t + sum_k a_k sin(w_k t + phi_k), taken modulo the box: a
    periodic field, so the result depends on the box only through which period it selects.
    One numba pass (`particle_state_reference` is the numpy definition, within 1e-9 m).
    """
    t = check_finite("t", t)
    n = len(pop)
    pos = np.empty((n, 3))
    vel = np.empty((n, 3))
    _state_kernel(pop.home, pop.drift, pop.turb_amp, pop.turb_omega, pop.turb_phase, float(t),
                  np.asarray(box.lo, np.float64), np.asarray(box.size, np.float64),
                  bool(pop.turb_amp.any()), pos, vel)
    return ParticleState(pos, vel)


@numba.njit(parallel=True, cache=True)
def _state_kernel(home, drift, amp, omega, phase, t, lo, size, sway, pos, vel):
    n, k_terms = omega.shape
    for i in numba.prange(n):
        for c in range(3):
            p = home[i, c] * size[c] + drift[i, c] * t
            v = drift[i, c]
            if sway:  # rain has no sway: no sines
                for k in range(k_terms):
                    arg = omega[i, k] * t + phase[i, k, c]
                    p += amp[i, k, c] * math.sin(arg)
                    v += amp[i, k, c] * omega[i, k] * math.cos(arg)
            # the periodic field: p - lo taken modulo the box size (Python's sign convention,
            # as np.mod: the result lies in [0, size))
            pos[i, c] = lo[c] + (p - lo[c]) % size[c]
            vel[i, c] = v


def particle_state_reference(pop: Population, t: float, box: SpawnBox) -> ParticleState:
    """`particle_state` in numpy: its definition."""
    t = check_finite("t", t)
    size = np.asarray(box.size, dtype=np.float64)
    lo = np.asarray(box.lo, dtype=np.float64)
    p = pop.home * size + pop.drift * t
    v = pop.drift
    if pop.turb_amp.any():  # rain has no sway: skip N x K x 3 sines
        arg = pop.turb_omega[:, :, None] * t + pop.turb_phase  # (N, K, 3)
        p = p + (pop.turb_amp * np.sin(arg)).sum(1)
        v = v + (pop.turb_amp * pop.turb_omega[:, :, None] * np.cos(arg)).sum(1)
    return ParticleState(lo + np.mod(p - lo, size), v.copy() if v is pop.drift else v)


# --- streaks: what a particle looks like in one exposure -------------------------------------------
@dataclass(frozen=True)
class StreakShapes:
    """Gaussian shapes of N streaks: scales (N, 3) std-devs, metres, local z along the motion;
    quats (N, 4) wxyz rotating local z onto the direction of motion."""

    scales: np.ndarray
    quats: np.ndarray


def streak_shapes(velocity_rel: np.ndarray, *, exposure_s: float, radius_m: np.ndarray) -> StreakShapes:
    """Motion-blurred particles as Gaussians elongated along their velocity relative to the
    camera. velocity_rel: (N, 3) m/s; radius_m: (N,) or scalar, the particle's own std-dev.

    A particle of std-dev r moving a length L = |v| exposure_s during the exposure is a segment
    blurred by r; moment matching gives the along-motion std-dev sqrt(r^2 + L^2 / 12) (a
    uniform segment of length L has variance L^2 / 12) and r across.
    """
    exposure_s = check_positive("exposure_s", exposure_s, allow_zero=True)
    v = np.asarray(velocity_rel, dtype=np.float64).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius_m, dtype=np.float64), (len(v),))
    speed = np.linalg.norm(v, axis=1)
    length = speed * exposure_s
    scales = np.stack([r, r, np.sqrt(r * r + length * length / 12.0)], axis=1)
    # A Gaussian is symmetric about its mean: align local z with +-v, choosing the sign with
    # u_z >= 0 so the shortest-arc quaternion (1 + u_z, -u_y, u_x, 0) never degenerates (rain
    # falling straight down would otherwise be the antipodal case u = -z).
    moving = speed > 0
    u = np.where(moving[:, None], v / np.where(moving, speed, 1.0)[:, None], [0.0, 0.0, 1.0])
    u = np.where(u[:, 2:3] < 0, -u, u)
    q = np.stack([1.0 + u[:, 2], -u[:, 1], u[:, 0], np.zeros(len(u))], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return StreakShapes(scales, q)


# --- energy-conserving motion blur ------------------------------------------------------------------
STREAK_DILATION_PX2 = 0.3
"""The rasterizer's low-pass variance in pixels^2 (`RasterSettings.dilation_px2`, 3DGS's 0.3):
a sub-pixel drop's footprint is this wide whether it moves or not, so it enters the footprint
area that the opacity is normalised by."""


def footprint_quad(positions: np.ndarray, displacement: np.ndarray, radius_m: np.ndarray, *, w2c: np.ndarray,
                   fx: float, fy: float, dilation_px2: float = STREAK_DILATION_PX2) -> tuple[np.ndarray, np.ndarray]:
    """The projected footprint of a particle of std-dev r smeared along `displacement` (metres
    over the exposure), through the pinhole Jacobian at its centre (EWA, as the rasterizer).

    Sigma' = r^2 M M^T + s I + w w^T, M = J W (2 x 3), w = M d / sqrt(12) (a uniform segment of
    length |d| has variance |d|^2 / 12). With B = r^2 M M^T + s I, det Sigma' = det B (1 + w^T
    B^-1 w). positions, displacement: (N, 3) world; radius_m (N,). -> (det B (N,), q (N,) =
    w^T B^-1 w); particles behind the camera get det B = 1, q = 0 (they are never drawn).
    """
    p = np.asarray(positions, np.float64)
    rot, tr = w2c[:3, :3], w2c[:3, 3]
    pc = p @ rot.T + tr
    z = np.where(pc[:, 2] > 1e-6, pc[:, 2], 1.0)  # behind the camera: any safe z
    x, y = pc[:, 0], pc[:, 1]
    dc = np.asarray(displacement, np.float64) @ rot.T  # camera-space displacement
    # M d for the camera-space vector: J applied to it
    wx = fx * (dc[:, 0] / z - x * dc[:, 2] / (z * z)) / math.sqrt(12.0)
    wy = fy * (dc[:, 1] / z - y * dc[:, 2] / (z * z)) / math.sqrt(12.0)
    # M M^T = J J^T (W is a rotation): rows j0 = (fx/z, 0, -fx x/z^2), j1 = (0, fy/z, -fy y/z^2)
    r2 = np.asarray(radius_m, np.float64) ** 2
    a = r2 * (fx / z) ** 2 * (1.0 + (x / z) ** 2) + dilation_px2
    b = r2 * (fx / z) * (fy / z) * (x / z) * (y / z)
    c = r2 * (fy / z) ** 2 * (1.0 + (y / z) ** 2) + dilation_px2
    det = a * c - b * b
    q = (c * wx * wx - 2.0 * b * wx * wy + a * wy * wy) / det
    behind = pc[:, 2] <= 1e-6
    return np.where(behind, 1.0, det), np.where(behind, 0.0, q)


def streak_energy_scale(positions: np.ndarray, velocity_ref: np.ndarray, velocity_rel: np.ndarray,
                        radius_m: np.ndarray, *, exposure_s: float, w2c: np.ndarray, fx: float, fy: float,
                        dilation_px2: float = STREAK_DILATION_PX2) -> np.ndarray:
    """Opacity factor that keeps a streak's energy when the camera moves (Garg & Nayar, "Vision
    and Rain", IJCV 2007, Sec. 4: a streak's brightness at a pixel is the fraction of the
    exposure the drop spends on it, so it falls as the streak gets longer).

    A Gaussian of peak alpha o and footprint Sigma' integrates to o 2 pi sqrt(det Sigma') over
    the image; keeping that equal to the reference streak's (the same particle seen by a still
    camera, `velocity_ref`) gives o_rel = o sqrt(det Sigma'_ref / det Sigma'_rel), evaluated in
    screen space: a particle moving along the view ray is not stretched and not dimmed, a
    sub-pixel one is dimmed only past the rasterizer's one-pixel dilation. -> (N,) float64 > 0.
    """
    e = check_positive("exposure_s", exposure_s, allow_zero=True)
    vref = np.asarray(velocity_ref, np.float64).reshape(-1, 3)
    vrel = np.asarray(velocity_rel, np.float64).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius_m, np.float64), (len(vrel),))
    det_b, q_ref = footprint_quad(positions, vref * e, r, w2c=w2c, fx=fx, fy=fy, dilation_px2=dilation_px2)
    _, q_rel = footprint_quad(positions, vrel * e, r, w2c=w2c, fx=fx, fy=fy, dilation_px2=dilation_px2)
    return np.sqrt((1.0 + q_ref) / (1.0 + q_rel))


@numba.njit(cache=True)
def _footprint_q(px, py, pz, d0, d1, d2, r2, w2c, fx, fy, dilation):
    """`footprint_quad` of one particle: w^T B^-1 w (0 behind the camera)."""
    x = w2c[0, 0] * px + w2c[0, 1] * py + w2c[0, 2] * pz + w2c[0, 3]
    y = w2c[1, 0] * px + w2c[1, 1] * py + w2c[1, 2] * pz + w2c[1, 3]
    z = w2c[2, 0] * px + w2c[2, 1] * py + w2c[2, 2] * pz + w2c[2, 3]
    if z <= 1e-6:
        return 0.0
    dcx = w2c[0, 0] * d0 + w2c[0, 1] * d1 + w2c[0, 2] * d2
    dcy = w2c[1, 0] * d0 + w2c[1, 1] * d1 + w2c[1, 2] * d2
    dcz = w2c[2, 0] * d0 + w2c[2, 1] * d1 + w2c[2, 2] * d2
    wx = fx * (dcx / z - x * dcz / (z * z)) / math.sqrt(12.0)
    wy = fy * (dcy / z - y * dcz / (z * z)) / math.sqrt(12.0)
    a = r2 * (fx / z) ** 2 * (1.0 + (x / z) ** 2) + dilation
    b = r2 * (fx / z) * (fy / z) * (x / z) * (y / z)
    c = r2 * (fy / z) ** 2 * (1.0 + (y / z) ** 2) + dilation
    return (c * wx * wx - 2.0 * b * wx * wy + a * wy * wy) / (a * c - b * b)


@numba.njit(parallel=True, cache=True)
def _streak_kernel(pos, v_world, cam_v, radius, base, frac, exposure_s, w2c, fx, fy, dilation, scales, quats, alpha):
    for i in numba.prange(pos.shape[0]):
        f = frac[i]
        vx, vy, vz = v_world[i, 0] - cam_v[0], v_world[i, 1] - cam_v[1], v_world[i, 2] - cam_v[2]
        r = radius[i]
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        length = speed * exposure_s * f
        scales[i, 0] = r
        scales[i, 1] = r
        scales[i, 2] = math.sqrt(r * r + length * length / 12.0)
        ux, uy, uz = 0.0, 0.0, 1.0
        if speed > 0:
            ux, uy, uz = vx / speed, vy / speed, vz / speed
        if uz < 0:  # align with +-v so that u_z >= 0 (see `streak_shapes`)
            ux, uy, uz = -ux, -uy, -uz
        qn = math.sqrt((1.0 + uz) ** 2 + uy * uy + ux * ux)
        quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3] = (1.0 + uz) / qn, -uy / qn, ux / qn, 0.0
        r2 = r * r
        e = exposure_s
        q_ref = _footprint_q(pos[i, 0], pos[i, 1], pos[i, 2], v_world[i, 0] * e, v_world[i, 1] * e,
                             v_world[i, 2] * e, r2, w2c, fx, fy, dilation)
        ef = e * f
        q_rel = _footprint_q(pos[i, 0], pos[i, 1], pos[i, 2], vx * ef, vy * ef, vz * ef, r2, w2c, fx, fy, dilation)
        alpha[i] = min(base[i] * f * math.sqrt((1.0 + q_ref) / (1.0 + q_rel)), 1.0)


def energy_streaks(positions: np.ndarray, v_world: np.ndarray, camera_velocity, radius_m: np.ndarray,
                   opacity: np.ndarray, *, exposure_s: float, w2c: np.ndarray, fx: float, fy: float,
                   dilation_px2: float = STREAK_DILATION_PX2, fraction: np.ndarray | None = None) -> tuple[StreakShapes, np.ndarray]:
    """`streak_shapes` of the velocity relative to the camera and the peak alpha
    min(opacity x `streak_energy_scale`, 1) of N particles, in one numba pass (those two are
    its definition, test_energy_streaks_equal_their_definition). positions, v_world: (N, 3)
    world, m, m/s; camera_velocity (3,); radius_m, opacity (N,) (opacity: a still camera's).
    fraction (N,) in (0, 1] (default 1): each streak is that fraction of the exposure (a
    piece of a longer one, `streak_pieces`): its length and its share of the energy scale by it,
    the still camera's reference streak stays the whole exposure's.
    -> (shapes, alpha (N,) float32)."""
    e = check_positive("exposure_s", exposure_s, allow_zero=True)
    p = np.ascontiguousarray(positions, np.float64).reshape(-1, 3)
    n = len(p)
    scales, quats, alpha = np.empty((n, 3)), np.empty((n, 4)), np.empty(n)
    _streak_kernel(p, np.ascontiguousarray(v_world, np.float64).reshape(-1, 3), np.asarray(camera_velocity, np.float64),
                   np.ascontiguousarray(np.broadcast_to(radius_m, (n,)), np.float64),
                   np.ascontiguousarray(np.broadcast_to(opacity, (n,)), np.float64),
                   np.ones(n) if fraction is None else np.ascontiguousarray(np.broadcast_to(fraction, (n,)), np.float64), e,
                   np.ascontiguousarray(w2c, np.float64), float(fx), float(fy), float(dilation_px2), scales, quats, alpha)
    return StreakShapes(scales, quats), alpha.astype(np.float32)


MOTION_DEPTH_STEP = 0.1
"""A streak is one Gaussian only while the particle's camera depth changes over it by at most
this fraction of the depth: the pinhole projection is linear along a motion at constant depth
and not along one toward the camera, where the straight, centred Gaussian of the Jacobian at
the mean puts the energy in the wrong place (a drop 1 m ahead of a car at 70 m/s moves 1.2 m in
1/60 s). Longer ones are cut into pieces along the motion (`streak_pieces`); 0.025 is the
converged reference (`geoweather bench --only rain`, rows rain/motion_pieces/*)."""
MOTION_MAX_PIECES = 16
"""Most pieces a streak is cut into (a drop within ~0.6 m of a camera at 70 m/s needs more; it
lies at the near plane, where the projection is not drawn anyway)."""


@dataclass(frozen=True)
class StreakPieces:
    """M pieces of N streaks: parent (M,) int64 index of the streak each comes from; positions
    (M, 3) world, the piece's centre at its time in the exposure; fraction (M,) of the exposure."""

    parent: np.ndarray
    positions: np.ndarray
    fraction: np.ndarray


def streak_pieces(positions: np.ndarray, velocity_rel: np.ndarray, *, exposure_s: float, w2c: np.ndarray,
                  near_m: float, depth_step: float = MOTION_DEPTH_STEP, max_pieces: int = MOTION_MAX_PIECES) -> StreakPieces:
    """Cut each streak into k = ceil(|dz| / (depth_step z)) pieces (1 <= k <= max_pieces) of
    equal time, dz the change of camera depth z over the exposure (velocity_rel (N, 3) m/s
    relative to the camera): piece j is the particle at time ((j + 1/2) / k - 1/2) x exposure_s
    from the middle of it. The image of the whole exposure is the mean of the images of its
    instants, so as depth_step -> 0 the pieces converge to the particle's exact perspective
    trajectory. Pieces at or behind the near plane (the particle has passed the camera, or not
    yet come in front of it) are dropped. positions (N, 3) world, at mid-exposure."""
    check_positive("depth_step", depth_step)
    p = np.asarray(positions, np.float64).reshape(-1, 3)
    v = np.asarray(velocity_rel, np.float64).reshape(-1, 3)
    n = len(p)
    z = p @ w2c[2, :3] + w2c[2, 3]
    dz = np.abs(v @ w2c[2, :3]) * exposure_s
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(z > 0, np.ceil(dz / (depth_step * np.where(z > 0, z, 1.0))), 1.0)
    k = np.clip(k, 1, int(max_pieces)).astype(np.int64)
    if n == 0 or (k == 1).all():  # every streak is one piece: the particles as they are
        return StreakPieces(np.arange(n), p, np.ones(n))
    parent = np.repeat(np.arange(n), k)
    start = np.cumsum(k) - k
    j = np.arange(len(parent)) - start[parent]
    kk = k[parent].astype(np.float64)
    tau = ((j + 0.5) / kk - 0.5) * exposure_s
    pos = p[parent] + v[parent] * tau[:, None]
    front = np.flatnonzero(pos @ w2c[2, :3] + w2c[2, 3] > near_m)
    return StreakPieces(parent[front], pos[front], (1.0 / kk)[front])


# --- rain as a medium -----------------------------------------------------------------------------
RAIN_EXTINCTION_EFFICIENCY = 2.0
"""Extinction efficiency Q_ext of drops much larger than the wavelength (the extinction
paradox: geometric shadow plus diffraction, van de Hulst 1957, Sec. 8.22)."""


def rain_extinction_per_m(rate_mm_h: float, *, d_min_mm: float = 0.0, d_max_mm: float = DROP_D_MAX_MM) -> float:
    """Extinction coefficient of rain, 1/m, in visible light, from the Marshall-Palmer sizes:

        sigma = integral over D of Q_ext pi (D/2)^2 N0 exp(-Lambda D) dD
              = (pi/2) N0 [-exp(-Lambda D) (D^2/Lambda + 2 D/Lambda^2 + 2/Lambda^3)] from d_min to d_max

    (D in metres, N0 = 8e6 m^-4); over all sizes it is pi N0 / Lambda^3 = 3.65e-4 R^0.63 /m,
    a visibility 3.912 / sigma of 3.9 km at 5 mm/h and 0.91 km at 50 mm/h. The widely used
    empirical attenuation of rain in free-space optics, 1.076 R^0.67 dB/km (Carbonneau 1998,
    in Kim & Korevaar, Proc. SPIE 4214, 2001), is 2.48e-4 R^0.67 /m: this closed form is
    1.26-1.38x that between 5 and 50 mm/h (a test holds both). Rate 0: no rain, 0."""
    if check_positive("rate_mm_h", rate_mm_h, allow_zero=True) == 0.0:
        return 0.0
    lam = marshall_palmer_slope(rate_mm_h) * 1e3  # 1/m
    n0 = MP_N0_PER_M3_MM * 1e3  # m^-4

    def antiderivative(d_m: float) -> float:
        if math.isinf(d_m):
            return 0.0
        return -math.exp(-lam * d_m) * (d_m * d_m / lam + 2.0 * d_m / lam**2 + 2.0 / lam**3)

    integral = antiderivative(d_max_mm * 1e-3) - antiderivative(d_min_mm * 1e-3)
    return RAIN_EXTINCTION_EFFICIENCY * math.pi / 4.0 * n0 * integral


def rain_number_flux(rate_mm_h: float, *, d_min_mm: float, d_max_mm: float = DROP_D_MAX_MM, steps: int = 256) -> float:
    """Drops of diameter in [d_min, d_max] reaching a square metre of ground per second,
    integral of N(D) v(D) dD (Marshall-Palmer sizes, Atlas et al. fall speeds), by the
    midpoint rule on `steps` cells (the integrand is smooth: 256 cells are exact to 1e-5)."""
    if check_positive("rate_mm_h", rate_mm_h, allow_zero=True) == 0.0 or d_max_mm <= d_min_mm:
        return 0.0
    lam = marshall_palmer_slope(rate_mm_h)
    h = (d_max_mm - d_min_mm) / steps
    d = d_min_mm + h * (np.arange(steps) + 0.5)
    return float((MP_N0_PER_M3_MM * np.exp(-lam * d) * rain_terminal_velocity(d)).sum() * h)
