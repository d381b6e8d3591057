"""Rain and falling snow: particles as depth-tested Gaussians, rain as a medium, splashes and
ripples, shelter, wet streets, puddles.

WeatherCity (supp. §1.1) renders rain and snow as Gaussian primitives; geoweather gives them
physical units. Its defaults, in its scene units, and ours in metres:

| | WeatherCity | geoweather |
|---|---|---|
| rain count | 40,000 | from the rate: Marshall-Palmer drops >= `min_drop_mm` in the spawn box (5 mm/h -> ~47,000), or `count` |
| rain colour | (0.7, 0.7, 0.8) | `look="environment"`: the radiance of what the drop sees (below); `look="fixed"` (`Rain.weathercity()`): WeatherCity's |
| rain opacity | 0.13 | 0.13 at the streak a still camera sees; scaled to keep each drop's energy when the camera moves (below) |
| rain scale | (0.0025, 0.0025, 0.075) | across: the drop radius D/2 (0.75-3 mm); along: sqrt((D/2)^2 + L^2/12), L = speed x exposure (a 2 mm drop at 6.5 m/s over 1/60 s: 31 mm, aspect ~30:1 as WeatherCity's) |
| snow count | 16,000 (60,000 in its code) | 16,000 |
| snow colour, opacity | (0.9, 0.9, 0.95), 0.2 | albedo 0.9 lit by the sun (Lambert-sphere phase) and the sky; `look="fixed"`: WeatherCity's; 0.2 |
| snow scale | (0.0064, 0.004, 0.004) | across: flake radius (1.5-4 mm); along: motion blur at ~1 m/s over 1/60 s (~5 mm) |

Motion blur conserves energy (Garg & Nayar, "Vision and Rain", IJCV 2007): a streak's alpha
falls as it gets longer, so a drop contributes the same to the frame whatever the camera's
speed (`physics.particles.streak_energy_scale`, in screen space). Overlapping streaks saturate
(alpha composites as 1 - prod(1 - a) < sum a): fainter, longer streaks overlap more but
saturate less; `tests/weather/test_rain_motion.py` measures both. A streak whose depth changes
by more than `MOTION_DEPTH_STEP` of itself over the exposure (a drop or flake ahead of a fast
car) is cut into pieces of equal time (`physics.particles.streak_pieces`): one straight
Gaussian centred on the particle misplaces a motion toward the camera and, summed over the
particles, put up to 86 % more flake energy into a 640x360 frame at 70 m/s; cut, the particle
mask and mean |rain - clear| stay within ~1.5 % of the still camera's at 10-70 m/s.

What a drop looks like (Garg & Nayar, "Photometric model of a rain drop", 2003/2004): a drop
is a wide-angle lens that refracts light from a ~165 degree cone of the environment around the
view direction toward the camera, so it is brighter than the background behind it, which
covers only the drop's own small solid angle. The drop's colour is the mean radiance of that
cone (`ENV_DIRS` directions per frame, traced through the scene and the sky) plus its ~6 %
external reflection of the whole environment.

Rain as a medium: extinction from the rain rate (`physics.particles.rain_extinction_per_m`,
Marshall-Palmer sizes, cross-checked against the empirical 1.076 R^0.67 dB/km), applied like
fog to every path segment and to the particles at their depth: 50 mm/h has a visibility of
~0.9 km.

Far drops (`merge.py`): heavy rain puts ~250,000 drops in view, nearly all sub-pixel beyond a
few metres; past `Rain.merge_far_m` they are merged per screen cell and depth bin into
moment-matched Gaussians of the same summed energy (a knob, off by default), measured against the exact sum over every drop in the bench rows rain/merge_far/*.

Splashes (`physics.splashes`): where the fall map says drops land, small short-lived Gaussians
(a crown and two droplets) at the rain's impact rate, deterministic in (seed, t). Ripples:
expanding rings tilt the puddles' mirror normal, and a flood's water normal where the rain
reaches it (`RainLayer.water_ripples`, which the flood asks of the frame's other layers), seen
through each pixel's footprint (rings finer than it are filtered out, `ripple_filter`).

Shelter (`shelter.py`): a particle below the first surface along its fall line is not drawn;
the first surface comes from a `FallMap` made once per scene in `prepare`, along the mean fall
direction (wind included).

Wet streets (`wet.py`): upward-facing surfaces that the rain reaches (the same map) darken as a
water film traps light (on every path, `shade_surface`) and gain a Fresnel-weighted mirror
reflection (primary rays, `apply_interface`, where a rough film's neighbours can share rays);
puddles fill the ground's depressions and mirror sharply.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ...config import ConfigError, check_color, check_positive, check_range, check_vector, set_frozen
from ...physics.media import KOSCHMIEDER, fog_blend, layer_blend, layer_breaks, optical_depth_layer
from ...physics.particles import (
    DROP_D_MAX_MM,
    MOTION_DEPTH_STEP,
    Population,
    SpawnBox,
    camera_box,
    energy_streaks,
    marshall_palmer_density,
    particle_state,
    rain_extinction_per_m,
    rain_number_flux,
    rain_population,
    streak_pieces,
)
from ...physics.splashes import (GRAVITY_M_S2, RIPPLE_MIN_RESPONSE, RippleField, check_profile_samples, ripple_filter,
                                 ripple_slopes, ripple_slopes_filtered, ripples_for_rate, splash_events)
from ...conventions import PARTICLE_NEAR_M
from ..base import NO_SURFACE_TO_SIZE, Medium, ParticleSplats, WeatherConfig, WeatherLayer, assumed_view_distance, register
from ._particle_kernels import BEHIND, DRAWN, SHELTERED, FallMapArrays, ParticleState, ViewTest, visibility_kernel
from .merge import merge_far
from .shelter import MAP_REACH_M, PARTICLE_TOL_M, FallMap, build_fall_map, camera_neighbourhood, plane_basis
from .wet import PUDDLE_MIN_DEPTH_M, WetWeights, build_puddle_map, shared_reflections, trace_reflections, wet_darkened, wet_weights

def reflection_block(block: int, subsamples) -> int:
    """The film's ray-sharing block for the buffers at hand: the configured one on the frame's
    pixels; on the anti-aliasing stage's sub-samples (k x k tiles side by side, one per pixel,
    `contracts.SubSamples`) the largest block that divides k, so a block never spans two
    tiles (two pixels that may lie anywhere on screen)."""
    return int(block) if subsamples is None else math.gcd(int(block), int(subsamples.k))


MAX_PARTICLES = 1_000_000
"""Particle state is ~220 bytes a particle (float64 motion constants): past a million the
population alone is >200 MB, so larger counts are refused with a clear message."""
DEFAULT_BOX_M = (14.0, 14.0, 7.0)
"""The spawn box (x, y, up) of a rain or snowfall that gives none, metres, on a scene whose
metres are known (a given or measured scale, the built-in scenes)."""
DEFAULT_BOX_AHEAD_M = 6.0
"""... and how far its centre sits in front of the camera."""
BOX_VIEW_DISTANCES = (1.05, 1.05, 0.52)
"""On a scene whose metres rest on an assumption (`Scene.scale_is_assumed`), the box in view
distances (`Scene.view_distance_m`): the street's box at its 13.4 m view distance. Fixed metres
on the fox (its cameras ~1 m from the wall) put ~1 m of air in front of the camera inside a
14 m box: a handful of drops, most of them behind the wall."""
AHEAD_VIEW_DISTANCES = 0.45
"""... and the box's centre this many view distances ahead (the street's 6 m)."""


@dataclass(frozen=True)
class ChosenBox:
    """The spawn box `spawn_box` chose for a rain or snowfall on one scene."""

    size_m: tuple[float, float, float]
    """(x, y, up), metres."""
    ahead_m: float
    """How far its centre sits in front of the camera, metres."""
    k: float
    """Its size over `DEFAULT_BOX_M`'s where the size was chosen for a scene of assumed scale, else 1."""
    how: str
    """How it was chosen, for describe() and the geoweather: line."""


def spawn_box(scene, *, box_m=None, box_ahead_m=None) -> ChosenBox:
    """The spawn box of a rain or snowfall on `scene`: what the config gives is kept; what it
    leaves None is `DEFAULT_BOX_M` / `DEFAULT_BOX_AHEAD_M` on a scene of known scale (or one whose
    cameras see no surface; scene None: those too), else the street's box sized to the scene's
    view distance (`BOX_VIEW_DISTANCES`)."""
    assumed, dist = assumed_view_distance(scene)
    if dist is not None and (box_m is None or box_ahead_m is None):
        k = float(dist) * BOX_VIEW_DISTANCES[0] / DEFAULT_BOX_M[0]
        box = tuple(float(dist) * b for b in BOX_VIEW_DISTANCES) if box_m is None else tuple(box_m)
        ahead = AHEAD_VIEW_DISTANCES * float(dist) if box_ahead_m is None else float(box_ahead_m)
        chosen = ("the street's box and its distance ahead" if box_m is None and box_ahead_m is None else
                  "the street's box (box_ahead_m as given)" if box_m is None else
                  "the street's distance ahead (box_m as given)")
        how = (f"box {' x '.join(f'{b:.3g}' for b in box)} m, {ahead:.3g} m ahead: {chosen} at the {dist:.3g} m "
               f"its cameras see the scene from (its metres are assumed, so 14 m means nothing there; give box_m "
               f"and box_ahead_m to choose)")
        return ChosenBox(box, ahead, k if box_m is None else 1.0, how)
    box = DEFAULT_BOX_M if box_m is None else tuple(box_m)
    ahead = DEFAULT_BOX_AHEAD_M if box_ahead_m is None else float(box_ahead_m)
    why = f": the default, {NO_SURFACE_TO_SIZE}" if assumed and (box_m is None or box_ahead_m is None) else ""
    return ChosenBox(box, ahead, 1.0, f"box {' x '.join(f'{b:g}' for b in box)} m, {ahead:g} m ahead{why}")


def check_chosen_count(where: str, n: int, box: ChosenBox, scene) -> int:
    """`MAX_PARTICLES` on a count chosen at prepare (from the rate, or for the scene's scale):
    a one-line ConfigError naming `where`, the view distance, the box and the count."""
    if n <= MAX_PARTICLES:
        return int(n)
    dist = assumed_view_distance(scene)[1]
    seen = f"a view distance of {dist:.3g} m, " if dist is not None else ""
    raise ConfigError(f"{where}: {n} particles in the {' x '.join(f'{b:.3g}' for b in box.size_m)} m box "
                      f"({seen}{box.how.split(':')[0]}) exceed the bound of {MAX_PARTICLES}; give count or box_m")


@dataclass(frozen=True)
class RainSpawn:
    """What `Rain.spawn` chose for one scene."""

    box: ChosenBox
    count: int
    """Drops in the box."""
    how: str
    """How box and count were chosen."""


# --- particle rendering (a pure function of the population, t, camera and scene depth) --------
@dataclass(frozen=True)
class ParticleLook:
    """How one kind of particle looks: linear RGB `color`, peak `opacity` of the streak a still
    camera sees, exposure time, and the largest relative change of depth over one piece of a
    streak (`physics.particles.MOTION_DEPTH_STEP`)."""

    color: tuple[float, float, float]
    opacity: float
    exposure_s: float
    depth_step: float = MOTION_DEPTH_STEP


RAIN_LOOK = ParticleLook((0.7, 0.7, 0.8), 0.13, 1.0 / 60.0)
"""WeatherCity's rain (its `look="fixed"` preset, `Rain.weathercity()`)."""
SNOW_LOOK = ParticleLook((0.9, 0.9, 0.95), 0.2, 1.0 / 60.0)
LOOKS = ("environment", "fixed")
SNOW_LOOKS = ("lit", "fixed")


def particle_splats(pop: Population, t: float, camera, *, box: SpawnBox, look: ParticleLook,
                    fall_map: FallMap | None = None, camera_velocity=(0.0, 0.0, 0.0),
                    color: np.ndarray | None = None) -> tuple[ParticleSplats, dict]:
    """The particles of `pop` at time t that `camera` can see, as streak Gaussians.

    Particles behind the camera's near plane are dropped before anything else, then those the
    fall map shelters, then those whose streak cannot touch the image (`_in_view`), all in one
    numba pass (`_reference.particle_splats_reference` is the numpy definition); streaks are stretched by
    the velocity relative to the camera and their opacity scaled so each keeps the energy of
    the streak a still camera sees (`streak_energy_scale`; a camera moving with the drops makes
    them shorter and denser, up to alpha 1). color: (3,) or (N, 3) for the drawn particles
    (default `look.color`), or a callable (positions (K, 3)) -> (K, 3).
    -> (splats, counts of particles {"total", "in_front", "sheltered", "in_view"}).
    """
    state = particle_state(pop, t, box)
    w2c = np.linalg.inv(camera.c2w)
    flags = np.empty(len(pop), np.uint8)
    fm = fall_map
    none2, v0 = np.zeros((0, 0), np.float32), np.zeros(3)
    visibility_kernel(
        ParticleState(state.positions, state.velocities),
        ViewTest(w2c, float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy), int(camera.width),
                 int(camera.height), PARTICLE_NEAR_M, float(look.exposure_s), np.asarray(camera_velocity, np.float64),
                 VIEW_REACH_M, VIEW_MARGIN_PX),
        FallMapArrays(none2 if fm is None else fm.dist, np.zeros(2) if fm is None else np.asarray(fm.origin, np.float64),
                      1.0 if fm is None else float(fm.cell_m), 0.0 if fm is None else float(fm.top),
                      *((v0, v0, v0, v0) if fm is None else (np.asarray(a, np.float64) for a in (fm.fall_dir, fm.up, fm.e1, fm.e2))),
                      float(PARTICLE_TOL_M)),
        flags)
    n_of = np.bincount(flags, minlength=4)
    counts = {"total": len(pop), "in_front": int(len(pop) - n_of[BEHIND]), "sheltered": int(n_of[SHELTERED]),
              "in_view": int(n_of[DRAWN])}
    keep = np.flatnonzero(flags == DRAWN)
    return _streaks(state, pop, keep, camera, w2c, look, camera_velocity, color), counts


def _streaks(state, pop: Population, keep: np.ndarray, camera, w2c: np.ndarray, look: ParticleLook, camera_velocity,
             color) -> ParticleSplats:
    pos = state.positions[keep]
    radius = pop.diameter_mm[keep] * 5e-4
    return moving_splats(pos, state.velocities[keep], radius, camera, w2c=w2c, look=look,
                         camera_velocity=camera_velocity, color=color(pos) if callable(color) else color)


VIEW_MARGIN_PX = 4.0
"""Beyond its streak's own extent, a particle this far outside the image is still kept (its
cut-off footprint with the one-pixel dilation reaches ~2 px)."""
VIEW_REACH_M = 0.02
"""... and its own size, metres, is bounded by this (a 6 mm drop's 3-sigma footprint is 9 mm)."""


def _in_view(pos: np.ndarray, vel: np.ndarray, camera, w2c: np.ndarray, exposure_s: float, camera_velocity) -> np.ndarray:
    """(N,) bool: the particle's streak may touch the image. Conservative: the centre must lie
    within the image widened by the streak's screen half-length bound (|J| <= f/z (1 + |x/z| +
    |y/z|) per metre of motion) and `VIEW_MARGIN_PX`; particles outside are never projected."""
    pc = pos @ w2c[:3, :3].T + w2c[:3, 3]
    z = np.maximum(pc[:, 2], PARTICLE_NEAR_M)
    xz, yz = pc[:, 0] / z, pc[:, 1] / z
    u = camera.fx * xz + camera.cx
    v = camera.fy * yz + camera.cy
    speed = np.linalg.norm(vel - np.asarray(camera_velocity, np.float64), axis=1)
    reach = (0.5 * speed * exposure_s + VIEW_REACH_M) * max(camera.fx, camera.fy) / z * (1.0 + np.abs(xz) + np.abs(yz)) + VIEW_MARGIN_PX
    return (u > -reach) & (u < camera.width + reach) & (v > -reach) & (v < camera.height + reach)


def moving_splats(pos: np.ndarray, v_world: np.ndarray, radius_m: np.ndarray, camera, *, w2c: np.ndarray,
                  look: ParticleLook, camera_velocity, color=None, opacity=None) -> ParticleSplats:
    """Particles at pos (N, 3) moving at v_world (N, 3) m/s as energy-conserving streaks seen
    from `camera` moving at camera_velocity (3,). opacity: (N,) peak alpha for a still camera
    (default look.opacity); color (3,) or (N, 3) (default look.color). A streak whose depth
    changes much over the exposure is cut into pieces (`streak_pieces`, `look.depth_step`); the
    Gaussians come from one numba pass (`energy_streaks`); `_reference.moving_splats_reference` is its
    numpy definition."""
    base = np.full(len(pos), look.opacity) if opacity is None else np.asarray(opacity, np.float64)
    v_rel = np.asarray(v_world, np.float64) - np.asarray(camera_velocity, np.float64)
    pc = streak_pieces(pos, v_rel, exposure_s=look.exposure_s, w2c=w2c, near_m=PARTICLE_NEAR_M,
                       depth_step=look.depth_step)
    i = pc.parent
    # a streak shorter than the still camera's (a camera moving with the drops) is denser, but
    # alpha cannot pass 1: the energy it would need beyond that is lost (saturation)
    shapes, alpha = energy_streaks(pc.positions, np.asarray(v_world, np.float64)[i], camera_velocity,
                                   np.broadcast_to(radius_m, (len(pos),))[i], base[i], exposure_s=look.exposure_s,
                                   w2c=w2c, fx=float(camera.fx), fy=float(camera.fy), fraction=pc.fraction)
    return ParticleSplats(pc.positions, shapes.scales, shapes.quats, alpha, _piece_colors(look, color, i))


def _piece_colors(look: ParticleLook, color, parent: np.ndarray) -> np.ndarray:
    col = np.asarray(look.color if color is None else color, np.float32)
    return np.broadcast_to(col, (len(parent), 3)) if col.ndim == 1 else col[parent]


def _concat_splats(parts: list[ParticleSplats]) -> ParticleSplats:
    parts = [p for p in parts if len(p)]
    if not parts:
        z = np.zeros((0, 3))
        return ParticleSplats(z, z, np.zeros((0, 4)), np.zeros(0, np.float32), np.zeros((0, 3), np.float32))
    if len(parts) == 1:
        return parts[0]
    cat = lambda name: np.concatenate([np.asarray(getattr(p, name)) for p in parts])
    return ParticleSplats(cat("positions"), cat("scales"), cat("quats"), cat("opacity"), cat("color"))


# --- what a drop and a flake look like -----------------------------------------------------------
DROP_FOV_DEG = 165.0
"""A drop refracts light toward the camera from a cone this wide about the view direction
(Garg & Nayar 2004, "Photometric model of a rain drop", Sec. 3: the drop's field of view)."""
DROP_REFLECTANCE = 0.06
"""Share of a drop's radiance from its external specular reflection (water's Fresnel averaged
over the sphere, ~0.06; Garg & Nayar: refraction dominates, reflection ~5-6 %)."""
ENV_DIRS = 24
"""Directions traced per frame for the drops' environment (12 for the reflection part)."""


def _fibonacci_sphere(n: int) -> np.ndarray:
    """n quasi-uniform unit vectors on the sphere (a Fibonacci lattice), deterministic."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def _cone_dirs(axis: np.ndarray, half_angle_deg: float, n: int) -> np.ndarray:
    """n directions uniform in solid angle within a cone about unit `axis` (Fibonacci)."""
    i = np.arange(n) + 0.5
    cos_max = math.cos(math.radians(half_angle_deg))
    z = 1.0 - (1.0 - cos_max) * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    local = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    e1, e2 = plane_basis(np.asarray(axis, np.float64))
    return local[:, :1] * e1 + local[:, 1:2] * e2 + local[:, 2:] * axis


def drop_radiance(tracer, camera, *, n_dirs: int = ENV_DIRS) -> np.ndarray:
    """Radiance (3,) float32 of a rain drop seen by `camera`: the mean of the environment over
    the drop's 165-degree cone about the view direction (sky and scene through the tracer,
    media included), plus its external reflection of the whole sphere of directions. Traced
    from the camera's centre: drops are within metres of it, the scene tens of metres away."""
    fwd = np.asarray(camera.forward, np.float64)
    d_refr = _cone_dirs(fwd, DROP_FOV_DEG / 2, n_dirs)
    d_refl = _fibonacci_sphere(max(n_dirs // 2, 4))
    dirs = np.concatenate([d_refr, d_refl]).astype(np.float32)
    origin = np.asarray(camera.origin, np.float32)
    rgb, _ = tracer.radiance(origin, dirs)
    refr = rgb[: len(d_refr)].mean(0)
    refl = rgb[len(d_refr):].mean(0)
    return ((1.0 - DROP_REFLECTANCE) * refr + DROP_REFLECTANCE * refl).astype(np.float32)


SNOW_ALBEDO = 0.9
"""Single-flake albedo (fresh snow reflects ~90 % of visible light)."""


def flake_radiance(positions: np.ndarray, eye: np.ndarray, sky, up: np.ndarray, *, albedo: float = SNOW_ALBEDO) -> np.ndarray:
    """Radiance (N, 3) float32 of snow flakes at positions (N, 3) seen from `eye`, lit by the
    sun and the sky (the scene's `lambert` convention: albedo x (irradiance x cos + ambient)).

    A flake is a small Lambertian sphere: its mean radiance over the visible disc is the
    geometric albedo 2/3 x albedo times the Lambert phase law Phi(a) = (sin a + (pi - a) cos a)
    / pi at the phase angle a between the sun and the eye (Russell 1916; Phi(0) = 1 sunlit from
    behind the camera, Phi(pi) = 0 against the sun); ambient is the sky and ground light over the
    sphere's normals (the mean of `Sky.ambient` over them: half sky, half ground). No shadowing
    of the sun by the scene (a flake in a building's shadow is lit as in the open)."""
    p = np.asarray(positions, np.float64)
    to_eye = np.asarray(eye, np.float64)[None, :] - p
    to_eye /= np.maximum(np.linalg.norm(to_eye, axis=1, keepdims=True), 1e-9)
    sun = np.asarray(sky.sun.dir, np.float64)
    a = np.arccos(np.clip(to_eye @ sun, -1.0, 1.0))
    phase = (np.sin(a) + (math.pi - a) * np.cos(a)) / math.pi
    sky_avg = 0.5 * (np.asarray(sky.zenith) + np.asarray(sky.horizon))
    ambient = 0.5 * sky_avg + 0.5 * np.asarray(sky.ground)
    sun_up = float(sun @ np.asarray(up, np.float64)) > 0  # a sun below the horizon lights nothing
    direct = (2.0 / 3.0) * phase[:, None] * np.asarray(sky.sun.irradiance)[None, :] * sun_up
    return (albedo * (direct + ambient[None, :])).astype(np.float32)


# --- rain as a medium ------------------------------------------------------------------------------
RAIN_CLOUD_BASE_M = 1500.0
"""Rain fills the air below its cloud base (nimbostratus bases lie ~0.5-2 km up): a ray to the
sky leaves the rain there, so the sky is seen through ~1.5 km of rain, not painted over."""
RAIN_CLEAR_BEYOND_M = 5000.0
"""... and a level ray leaves the shower beyond 5 km, as fog's default `clear_beyond_m`."""


class RainMedium(Medium):
    """Homogeneous extinction of the rain's drops (Beer-Lambert, as fog) in the layer below the
    cloud base, clear beyond `far_m` along a ray, in-scattering the environment's mean radiance.
    As the rate goes to 0 the frame goes continuously to the clear one, sky included."""

    def __init__(self, sigma_per_m: float, color, *, top_m: float = RAIN_CLOUD_BASE_M,
                 far_m: float = RAIN_CLEAR_BEYOND_M):
        self.sigma = float(sigma_per_m)
        self.color = np.asarray(color, np.float32)
        self.top_m = float(top_m)
        self.far_m = float(far_m)

    def optical_depth(self, origins, dirs, dist):
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        v = np.asarray(dirs, np.float64).reshape(-1, 3)
        d = np.asarray(dist, np.float64)
        oz = np.broadcast_to(o[:, 2], d.shape) if o.shape[0] == 1 else o[:, 2]
        return optical_depth_layer(self.sigma, self.top_m, oz, v[:, 2], d, self.far_m)

    def layer(self):
        """(sigma, top_m, far_m, color): the rain's medium is a homogeneous layer."""
        return (self.sigma, self.top_m, self.far_m, self.color)

    def breaks(self, origins, dirs):
        oz = np.broadcast_to(np.asarray(origins, np.float64).reshape(-1, 3), np.shape(dirs))[:, 2]
        return layer_breaks(self.top_m, oz, np.asarray(dirs)[:, 2], self.far_m)

    def attenuate(self, radiance, origins, dirs, dist):
        if self.sigma == 0.0:
            return radiance
        o = np.asarray(origins).reshape(-1, 3)
        # one origin broadcast over the rays (a camera's primary rays) is passed as one
        oz = o[:1, 2] if o.strides[0] == 0 else o[:, 2]
        return layer_blend(radiance, self.sigma, self.top_m, oz, np.asarray(dirs).reshape(-1, 3)[:, 2], dist,
                           self.color, self.far_m)

    def attenuate_reference(self, radiance, origins, dirs, dist):
        """`attenuate` in numpy (`fog_blend` of `optical_depth`): its definition."""
        if self.sigma == 0.0:
            return radiance
        return fog_blend(radiance, self.optical_depth(origins, dirs, dist), self.color)


def environment_mean(sky, up, *, n: int = 64) -> np.ndarray:
    """Mean sky-model radiance (3,) over the sphere (sky above, ground below): the light a
    medium of big, forward-scattering drops scatters toward the camera."""
    return sky.radiance(_fibonacci_sphere(n).astype(np.float32), np.asarray(up, np.float32)).mean(0).astype(np.float32)


# --- splashes ---------------------------------------------------------------------------------------
SPLASH_LIFE_S = 0.05
"""A splash's crown and droplets last ~50 ms (high-speed imaging of drops on a wet street)."""
SPLASH_MIN_DROP_MM = 1.5
"""Splashes of smaller drops are too small to see; they are not drawn."""
MAX_SPLASH_SITES = 60_000
"""Bound on splashes alive at once (a 50 mm/h downpour over the 14 x 14 m box is ~19,000)."""
SPLASH_DROPLETS = 2
"""Droplets thrown up by each splash, beside its crown."""


def splash_splats(seed: int, t: float, camera, *, n_sites: int, box: SpawnBox, fall_map: FallMap,
                  look: ParticleLook, camera_velocity, color, w2c: np.ndarray) -> ParticleSplats:
    """The splashes alive at t in the box's footprint: a flat crown spreading at ~0.3 m/s and
    two droplets thrown up at 0.5-1.3 m/s (ballistic), each fading over its life, at the first
    surface along the fall line (the fall map). Deterministic in (seed, t) (`splash_events`)."""
    fm = fall_map
    lo = np.array([np.asarray(box.lo) @ fm.e1, np.asarray(box.lo) @ fm.e2])
    size = np.array([box.size[0], box.size[1]], np.float64)  # world-axis box: e1, e2 are x, y for +Z up
    ev = splash_events(seed, t, n_sites=n_sites, lo=lo, size=size, life_s=SPLASH_LIFE_S, n_uniforms=3 * SPLASH_DROPLETS)
    # the first surface under each site along the fall line, from the map's top plane
    i = np.floor((ev.uv[:, 1] - fm.origin[1]) / fm.cell_m).astype(np.int64)
    j = np.floor((ev.uv[:, 0] - fm.origin[0]) / fm.cell_m).astype(np.int64)
    ny, nx = fm.dist.shape
    on = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
    dist = np.full(len(i), np.inf)
    dist[on] = fm.dist[i[on], j[on]]
    ok = np.flatnonzero(np.isfinite(dist))
    if len(ok) == 0:
        return _concat_splats([])
    uv, age, u, dist = ev.uv[ok], ev.age[ok], ev.u[ok], dist[ok]
    up = fm.up
    ground = uv[:, :1] * fm.e1 + uv[:, 1:] * fm.e2 + fm.top * up + dist[:, None] * fm.fall_dir
    fade = 1.0 - age / SPLASH_LIFE_S
    # the crown: a flat ring of water (a disc Gaussian) spreading from the drop's size
    rc = 1.5e-3 + 0.3 * age
    m = len(ok)
    crown_scales = np.stack([rc, rc, 0.35 * rc], 1)
    q_up = _quat_z_to(up)
    crown = ParticleSplats(ground + (0.5 * crown_scales[:, 2:]) * up, crown_scales, np.broadcast_to(q_up, (m, 4)),
                           (0.35 * fade).astype(np.float32), np.broadcast_to(np.asarray(color, np.float32), (m, 3)))
    # droplets: thrown up and out, falling back under gravity
    parts = [crown]
    for k in range(SPLASH_DROPLETS):
        az = 2 * math.pi * u[:, 3 * k]
        v_out = 0.3 + 0.7 * u[:, 3 * k + 1]
        v_up = 0.5 + 0.8 * u[:, 3 * k + 2]
        v0 = v_out[:, None] * (np.cos(az)[:, None] * fm.e1 + np.sin(az)[:, None] * fm.e2) + v_up[:, None] * up
        pos = ground + v0 * age[:, None] - 0.5 * GRAVITY_M_S2 * (age**2)[:, None] * up + 1e-3 * up
        vel = v0 - GRAVITY_M_S2 * age[:, None] * up
        parts.append(moving_splats(pos, vel, np.full(m, 0.6e-3), camera, w2c=w2c, look=look,
                                   camera_velocity=camera_velocity, color=color, opacity=0.5 * fade))
    return _concat_splats(parts)


def _quat_z_to(axis: np.ndarray) -> np.ndarray:
    """wxyz quaternion turning local z onto unit `axis` (shortest arc; identity for +z)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    if a[2] < -0.999999:  # antipodal: half a turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([1.0 + a[2], -a[1], a[0], 0.0])
    return q / np.linalg.norm(q)


def drop_submerged(splats: ParticleSplats, layers, t: float) -> ParticleSplats:
    """The splats that are not under any layer's water at time t: rain and snow do not fall
    through a flood (a camera under the water sees none around it)."""
    if len(splats) == 0:
        return splats
    under = np.zeros(len(splats), bool)
    for layer in layers:
        m = layer.submerged(splats.positions, t)
        if m is not None:
            under |= m
    if not under.any():
        return splats
    keep = np.flatnonzero(~under)
    return ParticleSplats(splats.positions[keep], splats.scales[keep], splats.quats[keep], splats.opacity[keep],
                          splats.color[keep])


def _check_count(where: str, count) -> int | None:
    if count is None:
        return None
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
        raise ConfigError(f"{where}: expected an integer >= 0, got {count!r}")
    if count > MAX_PARTICLES:
        raise ConfigError(f"{where}: {count} particles exceed the bound of {MAX_PARTICLES} "
                          f"(~{count * 224 // 2**20} MB of particle state); lower it or shrink box_m")
    return int(count)


def _check_box(where: str, box_m) -> tuple[float, float, float]:
    box = check_vector(where, box_m, 3)
    for i, s in enumerate(box):
        check_positive(f"{where}[{i}]", s)
    return box


def _mean_fall_dir(pop: Population, up: np.ndarray) -> np.ndarray:
    """The population's mean fall direction (unit); straight down when it does not move."""
    if len(pop) == 0:
        return -np.asarray(up, np.float64)
    d = pop.drift.mean(0)
    n = np.linalg.norm(d)
    return d / n if n > 0 else -np.asarray(up, np.float64)


# --- configs ------------------------------------------------------------------------------------
@register
@dataclass(frozen=True)
class Rain(WeatherConfig):
    """Falling rain as energy-conserving streaks lit by their environment, a medium, splashes
    and ripples; wet streets and puddles. `Rain.weathercity()`: WeatherCity's fixed look."""

    name: ClassVar[str] = "rain"
    infinite_ok: ClassVar[frozenset] = frozenset({"merge_far_m"})

    rate_mm_h: float = 5.0
    """Rain rate in mm/h: Marshall-Palmer drop sizes (so fall speeds and streaks) and, unless
    `count` is given, the number of drops. 0: no falling rain (streets may still be wet)."""
    count: int | None = None
    """Drops in the spawn box; None: the Marshall-Palmer density of drops >= min_drop_mm there,
    and where the box is chosen for a scene of assumed scale (`spawn_box`, k times the default
    box), 1 / k times that density (said in describe): the streaks, which keep their metres, then
    cover as much of the frame as over the street's depth of air. The rate's ~17 drops in the
    fox's 1 m box did not read as rain; the default box's 46,723 in it were a curtain."""
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Wind velocity, m/s, world axes: drops drift with it and their streaks and shelter tilt."""
    exposure_s: float = RAIN_LOOK.exposure_s
    """Camera exposure in seconds: streak length = speed x exposure."""
    wetness: float = 0.8
    """0 dry .. 1 soaked: darkening and gloss of upward-facing surfaces the rain reaches."""
    puddles: float = 0.5
    """0 none .. 1 full: the fraction of each ground depression's depth that holds water."""
    reflection_block_px: int = 2
    """Wet films (rough) share one reflection ray per block x block pixels on one surface;
    puddles trace every pixel. 1: every glossy pixel traces its own (the reference)."""
    min_drop_mm: float = 1.5
    """Smallest drawn drop diameter, mm: smaller drops are sub-pixel streaks beyond a metre or
    two and read as haze (add gw.Fog for it), so they are not particles."""
    look: str = "environment"
    """"environment": a drop's colour is the radiance of the 165-degree cone of scene and sky
    it refracts (Garg & Nayar), traced per frame; "fixed": `color` (WeatherCity's look)."""
    color: tuple[float, float, float] = RAIN_LOOK.color
    """Linear RGB of a streak with look="fixed" (WeatherCity's)."""
    opacity: float = RAIN_LOOK.opacity
    """Peak opacity of a streak as a still camera sees it (WeatherCity's); a moving camera's
    longer streaks are fainter by the same energy."""
    medium: bool = True
    """Extinction by the drops (Marshall-Palmer, `rain_extinction_per_m`) on every path, like fog."""
    splashes: bool = True
    """Splashes where drops land (the fall map), at the rain's impact rate."""
    ripples: bool = True
    """Expanding rings on puddles, at the rain's impact rate."""
    ripple_profile_samples: int = RippleField.profile_samples
    """The rings' slope profile tabulated at this many points (`RippleField.profile_samples`,
    <= 1.4e-4 degrees of normal at the default); 0: the exact rings, the reference render."""
    box_m: tuple[float, float, float] | None = None
    """Size of the spawn box that follows the camera, metres (x, y, up). None: the scene chooses,
    in `prepare` (`spawn_box`): `DEFAULT_BOX_M`, or sized to the view distance of a scene whose
    scale is assumed."""
    box_ahead_m: float | None = None
    """How far the box's centre sits in front of the camera, metres. None: as box_m."""
    merge_far_m: float = math.inf
    """Drops and splashes farther than this from the camera (camera z, metres) are merged, per
    `merge_cell_px` screen cell and depth bin, into Gaussians of the same summed energy
    (`merge.merge_far`: at 50 mm/h, 5 m turns ~250,000 drops in view into ~160,000; ~10 % of
    the frame's CPU, and a faint cell pattern in the far rain seen at 3x zoom, so it is not on
    by default). inf: none merged, every drop drawn (the exact sum, the reference of the bench
    rows rain/merge_far/*)."""
    merge_cell_px: float = 6.0
    """Screen cell, pixels of the rendered (supersampled) image, within which far drops are
    merged (`merge_far_m`): at supersample s a cell is 1/s of this in output pixels.
    Merging happens before the depth test, so a cell straddling a near silhouette shares one
    Gaussian between drops in front of and behind it (one more reason it is off by default)."""

    @classmethod
    def weathercity(cls, **kw) -> "Rain":
        """WeatherCity's rain: fixed colour (0.7, 0.7, 0.8) and opacity 0.13, no medium,
        splashes or ripples (its supp. §1.1)."""
        kw = {"look": "fixed", "color": RAIN_LOOK.color, "opacity": RAIN_LOOK.opacity, "medium": False,
              "splashes": False, "ripples": False, **kw}
        return cls(**kw)

    def __post_init__(self) -> None:
        rate = check_positive("rain.rate_mm_h", self.rate_mm_h, allow_zero=True)
        if self.look not in LOOKS:
            raise ConfigError(f"rain.look: one of {', '.join(LOOKS)}, got {self.look!r}")
        set_frozen(self, "wind", check_vector("rain.wind", self.wind, 3))
        check_positive("rain.exposure_s", self.exposure_s, allow_zero=True)
        check_range("rain.wetness", self.wetness, 0.0, 1.0)
        check_range("rain.puddles", self.puddles, 0.0, 1.0)
        check_range("rain.min_drop_mm", self.min_drop_mm, 0.1, 5.5)
        if isinstance(self.reflection_block_px, bool) or self.reflection_block_px not in range(1, 9):
            raise ConfigError(f"rain.reflection_block_px: must be an integer in 1..8, got {self.reflection_block_px!r}")
        set_frozen(self, "color", check_color("rain.color", self.color))
        check_range("rain.opacity", self.opacity, 0.0, 1.0)
        if self.box_m is not None:
            set_frozen(self, "box_m", _check_box("rain.box_m", self.box_m))
        if self.box_ahead_m is not None:
            check_positive("rain.box_ahead_m", self.box_ahead_m, allow_zero=True)
        if not self.merge_far_m > 0:
            raise ConfigError(f"rain.merge_far_m: must be a distance > 0 in metres (inf: no merging), got {self.merge_far_m!r}")
        check_positive("rain.merge_cell_px", self.merge_cell_px)
        set_frozen(self, "ripple_profile_samples", check_profile_samples("rain.ripple_profile_samples",
                                                                         self.ripple_profile_samples))
        if _check_count("rain.count", self.count) is None:
            # a given box's drops now; the default box's, or one chosen for the scene, at prepare (`spawn`)
            n = self.drops_in(self.box_m) if self.box_m is not None else 0
            if n > MAX_PARTICLES:
                raise ConfigError(f"rain.rate_mm_h: {self.rate_mm_h} mm/h means {int(n)} drops in box_m, over the "
                                  f"bound of {MAX_PARTICLES}; give count, raise min_drop_mm or shrink box_m")
        elif self.count > 0 and rate == 0:
            raise ConfigError("rain.count: drops need a rain rate; rate_mm_h is 0")

    @property
    def density_per_m3(self) -> float:
        """Marshall-Palmer drops >= min_drop_mm a cubic metre at rate_mm_h."""
        return marshall_palmer_density(self.rate_mm_h, d_min_mm=self.min_drop_mm, d_max_mm=DROP_D_MAX_MM)

    def drops_in(self, box) -> int:
        """Marshall-Palmer drops >= min_drop_mm at rate_mm_h in a box (x, y, up) metres."""
        return int(round(self.density_per_m3 * float(np.prod(box))))

    def drops_for(self, scene) -> int:
        """The drops `prepare` draws on `scene` (None: a scene of known scale): `spawn(scene).count`."""
        return self.spawn(scene).count

    def spawn(self, scene) -> "RainSpawn":
        """The spawn box (`spawn_box`) for `scene` and the drops in it: `count`; else the rate's in
        the box, or 1 / k the rate's density where the box was chosen k times the default's for a
        scene of assumed scale. A count from the rate over `MAX_PARTICLES` is a ConfigError."""
        box = spawn_box(scene, box_m=self.box_m, box_ahead_m=self.box_ahead_m)
        if self.count is not None:
            return RainSpawn(box, int(self.count), box.how)
        if box.k == 1.0:
            n = check_chosen_count("rain.rate_mm_h", self.drops_in(box.size_m), box, scene)
            return RainSpawn(box, n, box.how)
        # A frame's streak cover is density x streak length x width x the depth of air in view;
        # the streaks keep their metres, the air in view is k times the street's: 1 / k the density.
        n = check_chosen_count("rain.rate_mm_h", int(round(self.density_per_m3 * float(np.prod(box.size_m)) / box.k)), box, scene)
        return RainSpawn(box, n, (f"{box.how}; {n} drops, {1 / box.k:.3g} x the rate's density ({self.rate_mm_h:g} "
                                  f"mm/h): the streaks cover as much of the frame as the rate's do over a street's "
                                  f"depth of air (splashes and ripples keep the rate's flux)"))

    def prepare(self, scene, cameras, *, seed: int = 0) -> "RainLayer":
        spawned = self.spawn(scene)
        if assumed_view_distance(scene)[0] and (self.box_m is None or self.box_ahead_m is None):
            print(f"geoweather: rain: {spawned.how}", file=sys.stderr, flush=True)
        pop = rain_population(seed, spawned.count, rate_mm_h=max(self.rate_mm_h, 1e-6), wind=self.wind,
                              d_min_mm=self.min_drop_mm, up=scene.up)
        return RainLayer(self, scene, pop, seed=seed, cameras=cameras, spawned=spawned)


# --- layers ------------------------------------------------------------------------------------
class FallingLayer(WeatherLayer):
    """Falling particles over the frame, sheltered by the scene. Built by `prepare`."""

    def __init__(self, name: str, scene, pop: Population, look: ParticleLook, box_m, box_ahead_m: float, *,
                 lit: bool = False, cameras=(), box_from: str = ""):
        self.name = name
        self.lit = lit
        """Flakes lit by the sun and sky (`flake_radiance`) instead of `look.color`."""
        self.pop = pop
        self.look = look
        self.box_m = box_m
        self.box_ahead_m = box_ahead_m
        self.box_from = box_from
        """How the box was chosen (`spawn_box`), for describe()."""
        self.up = np.asarray(scene.up, np.float64)
        # the fall map is also what decides which surfaces get wet, so it is made even for
        # zero particles; an empty scene shelters nothing
        # maps over the cameras' neighbourhood only (a 1e6-m mesh's whole map would not fit)
        self.map_bounds = camera_neighbourhood(scene.bounds, list(cameras), up=self.up,
                                               reach_m=MAP_REACH_M + float(np.linalg.norm(box_m)) + abs(box_ahead_m))
        self.fall_map = (build_fall_map(scene.caster, self.map_bounds, up=self.up, fall_dir=_mean_fall_dir(pop, self.up),
                                        where=name)
                         if scene.n_faces else None)

    def box_for(self, camera) -> SpawnBox:
        return camera_box(camera.origin, camera.forward, size_m=self.box_m, ahead_m=self.box_ahead_m,
                          lift_m=self.box_m[2] / 4, up=self.up)

    def particles(self, ctx, buf) -> ParticleSplats | None:
        if len(self.pop) == 0:
            return None  # zero particles change nothing
        color = None
        if self.lit:
            sky, eye = ctx.tracer.scene.sky, ctx.camera.origin
            color = lambda pos: flake_radiance(pos, eye, sky, self.up)  # noqa: E731
        splats, _ = particle_splats(self.pop, ctx.t, ctx.camera, box=self.box_for(ctx.camera), look=self.look,
                                    fall_map=self.fall_map, camera_velocity=ctx.camera_velocity, color=color)
        return drop_submerged(splats, ctx.tracer.layers, ctx.t)

    def describe(self) -> dict:
        return {"particles": len(self.pop), "box_m": list(self.box_m), "box_ahead_m": self.box_ahead_m,
                "box_from": self.box_from,
                "fall_dir": None if self.fall_map is None else self.fall_map.fall_dir.tolist(),
                "look": "lit by sun and sky" if self.lit else {"color": list(self.look.color)},
                "opacity_still": self.look.opacity, "exposure_s": self.look.exposure_s,
                "motion_blur": "energy-conserving (Garg & Nayar 2007), screen space"}


class RainLayer(FallingLayer):
    """Rain: streaks, plus wet, glossy upward-facing surfaces and puddles."""

    def __init__(self, config: Rain, scene, pop: Population, *, seed: int = 0, cameras=(),
                 spawned: RainSpawn | None = None):
        """spawned: the box and count `Rain.spawn` chose; None: chosen here."""
        look = ParticleLook(config.color, config.opacity, config.exposure_s)
        spawned = config.spawn(scene) if spawned is None else spawned
        super().__init__(config.name, scene, pop, look, spawned.box.size_m, spawned.box.ahead_m, cameras=cameras,
                         box_from=spawned.how)
        self.config = config
        self.puddle_map = (build_puddle_map(scene.caster, scene.face_labels, self.map_bounds, up=self.up, fill=config.puddles)
                           if scene.n_faces and config.puddles > 0 else None)
        raining = len(pop) > 0
        self.medium = (RainMedium(rain_extinction_per_m(config.rate_mm_h), environment_mean(scene.sky, self.up))
                       if config.medium and raining else None)
        # splashes: sites alive at once = impact rate over the box's footprint x a splash's life.
        # A surface event's cover per m^2 (flux x its area x its life) has no depth of air in it:
        # the 1 / k density chosen for an assumed scale does not apply, only a given count does.
        # Drizzle with no drop in the box still splashes at the rate's flux.
        flux = rain_number_flux(config.rate_mm_h, d_min_mm=max(config.min_drop_mm, SPLASH_MIN_DROP_MM))
        if config.count is not None:
            flux *= len(pop) / max(config.drops_in(self.box_m), 1)
        self.splash_sites = (int(min(round(flux * self.box_m[0] * self.box_m[1] * SPLASH_LIFE_S), MAX_SPLASH_SITES))
                             if config.splashes and self.fall_map is not None else 0)
        # rings on puddles and on open water (a flood's, `water_ripples`) at the impact rate
        self.ripple_field = ripples_for_rate(flux, profile_samples=config.ripple_profile_samples) if config.ripples else None
        self.seed = int(seed)

    def describe(self) -> dict:
        d = super().describe()
        if self.config.look == "environment":
            d["look"] = f"environment radiance ({DROP_FOV_DEG:g}-degree cone, {ENV_DIRS} directions a frame)"
        if self.puddle_map is not None:
            wet = self.puddle_map.depth > PUDDLE_MIN_DEPTH_M
            d["puddle_area_m2"] = float(wet.sum() * self.puddle_map.cell_m**2)
        d["medium"] = None if self.medium is None else {
            "sigma_per_m": self.medium.sigma, "visibility_m": KOSCHMIEDER / self.medium.sigma if self.medium.sigma else None,
            "relation": "Marshall-Palmer, Q_ext = 2: sigma = pi N0 / Lambda^3 (truncated at 6 mm)",
            "cloud_base_m": self.medium.top_m, "clear_beyond_m": self.medium.far_m,
            "color": self.medium.color.tolist()}
        d["splash_sites"] = self.splash_sites
        d["merge_far_m"] = None if self.config.merge_far_m == math.inf else self.config.merge_far_m
        d["merge_cell_px"] = self.config.merge_cell_px
        d["splash_life_s"] = SPLASH_LIFE_S
        d["ripples"] = None if self.ripple_field is None else {"slots_per_cell": self.ripple_field.slots,
                                                              "cell_m": self.ripple_field.cell_m,
                                                              "profile_samples": self.ripple_field.profile_samples,
                                                              "on": "puddles and open water (a flood)"}
        return d

    def particles(self, ctx, buf) -> ParticleSplats | None:
        if len(self.pop) == 0 and not self.splash_sites:
            return None  # zero particles change nothing
        cam = ctx.camera
        color = drop_radiance(ctx.tracer, cam) if self.config.look == "environment" else None
        box = self.box_for(cam)
        drops = _concat_splats([])  # drizzle: splashes at the rate's flux with no drop in the box
        if len(self.pop):
            drops, _ = particle_splats(self.pop, ctx.t, cam, box=box, look=self.look, fall_map=self.fall_map,
                                       camera_velocity=ctx.camera_velocity, color=color)
            drops = drop_submerged(drops, ctx.tracer.layers, ctx.t)
        if self.splash_sites:
            splash = splash_splats(self.seed, ctx.t, cam, n_sites=self.splash_sites, box=box, fall_map=self.fall_map,
                                   look=self.look, camera_velocity=ctx.camera_velocity,
                                   color=self.look.color if color is None else color, w2c=np.linalg.inv(cam.c2w))
            drops = _concat_splats([drops, drop_submerged(splash, ctx.tracer.layers, ctx.t)])
        if self.config.merge_far_m < math.inf:
            drops, _ = merge_far(drops, cam, beyond_m=self.config.merge_far_m, cell_px=self.config.merge_cell_px)
        return drops

    def water_ripples(self, points: np.ndarray, t: float, footprint_m: np.ndarray) -> np.ndarray | None:
        """The rain's ripple rings on open water (a flood) at surface points (N, 3), time t, as
        the world gradient (N, 3) of their height seen through pixels of footprint_m (N,): the
        puddles' rings (`ripple_slopes`, same seed and rate), zero where the fall map shelters
        the water (under a roof, a bridge)."""
        if self.ripple_field is None:
            return None
        p = np.asarray(points, np.float64).reshape(-1, 3)
        grad = np.zeros_like(p)
        if len(p) == 0:
            return grad
        gain = ripple_filter(np.asarray(footprint_m, np.float64).reshape(-1), self.ripple_field)
        # only the points whose pixels can show a ring (`ripple_filter`; the rest get none
        # from `ripple_slopes` either): the shelter is looked up, and the rings drawn, there
        sel = np.flatnonzero(gain >= RIPPLE_MIN_RESPONSE)
        ps = p[sel]
        if self.fall_map is not None and len(sel):
            dry = self.fall_map.sheltered(ps)
            sel, ps = sel[~dry], ps[~dry]
        if len(sel):
            basis = self._ripple_basis()
            g = ripple_slopes_filtered(ps @ basis, t, self.seed, self.ripple_field, gain[sel])
            grad[sel] = g @ basis.T
        return grad

    def _ripple_basis(self) -> np.ndarray:
        """(3, 2) float64: the water plane's e1, e2 (`plane_basis` of up) as columns; p @ it is a
        point's plane coordinates (the ripples' uv), g @ its transpose a plane gradient in 3D."""
        return np.stack(plane_basis(self.up), 1)

    def _rippled(self, ww: WetWeights, points: np.ndarray, t: float) -> WetWeights:
        """The puddles' mirror normal tilted by the rain's ripple rings at time t."""
        sel = np.flatnonzero(ww.puddle)
        basis = self._ripple_basis()
        g = ripple_slopes(points[sel].astype(np.float64) @ basis, t, self.seed, self.ripple_field)
        n = self.up[None, :] - g @ basis.T
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        mirror = ww.mirror_normal.copy()
        mirror[sel] = n
        return WetWeights(ww.wet, ww.gloss, mirror, ww.puddle)

    def _weights(self, hits, dirs, labels):
        return wet_weights(hits.normal, dirs, hits.point, hits.hit, labels, up=self.up, wetness=self.config.wetness,
                           fall_map=self.fall_map, puddle_map=self.puddle_map)

    def shade_surface(self, tracer, origins, dirs, hits, labels, rgb):
        """Wet upward-facing surfaces the rain reaches are darker, on every path (primary and
        secondary); their mirror reflection is added to primary rays in `apply_interface`."""
        if self.config.wetness == 0 and self.puddle_map is None:
            return rgb
        ww = self._weights(hits, dirs, labels)
        sel = np.flatnonzero(ww.wet > 0)
        if len(sel) == 0:
            return rgb
        return wet_darkened(rgb, sel, ww.wet, tracer.albedo(hits.take(sel)))

    def apply_interface(self, ctx, buf) -> None:
        """The mirror reflection of wet films and puddles, for the frame's primary rays (where
        the pixel layout lets a rough film's neighbours share rays, `reflection_block_px`).
        Reflected rays go up and see only surfaces facing down, which are never reflected
        again: no recursion."""
        if self.config.wetness == 0 and self.puddle_map is None:
            return
        ww = self._weights(buf.hits, buf.dirs, buf.labels)
        if self.ripple_field is not None and ww.puddle.any():
            ww = self._rippled(ww, buf.hits.point, ctx.t)
        glossy, source = shared_reflections(ww.gloss, ww.puddle, buf.labels, buf.depth, ww.mirror_normal, h=buf.h, w=buf.w,
                                            block=reflection_block(self.config.reflection_block_px, ctx.subsamples))
        if len(glossy) == 0:
            return
        refl = trace_reflections(ctx.tracer, buf.dirs, buf.hits.point, ww, source)
        g = ww.gloss[glossy, None]
        buf.rgb[glossy] = buf.rgb[glossy] * (1.0 - g) + g * refl
