"""Flood: a gravity-aligned water surface with waves, Fresnel, glossy reflection and refraction.

ClimateNeRF's flood (supp. §1.1, Eqs. 12-16) with exact ray queries: the water plane is the
scene's fitted ground (seeded RANSAC, `geometry.planes`) raised by `level_m`; waves are a seeded,
time-animated height field (`physics.waves`); primary rays meet it in closed form or by a few
safeguarded Newton steps; reflection and refraction rays are Embree rays shaded like primary ones
(`weather.water`). In basin mode the water stands only where the ground below the level is
connected to a source or to the scene's border (`geometry.basin`). Adaptive anti-aliasing
re-samples only the pixels on or next to water that need it: the interface scores them
(`water_aa`) and the compositor's anti-aliasing stage re-renders them (`render.antialias`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar, Sequence

import numpy as np

from ...config import ConfigError, check_color, check_finite, check_positive, check_range, check_vector, set_frozen
from ...geometry.planes import Plane
from ...geometry.scene_frame import TABLE_CLOSE_SPACINGS
from ...physics.optics import LOBE_RULES
from ...physics.waves import height
from ...cameras import Camera
from ...contracts import AARequest, FrameBuffers, FrameContext, SceneView
from ..base import WeatherConfig, WeatherLayer, register
from . import stages
from .water import WATER, CoarseSecondary, Interleave, ScreenCache, WaterSurface, trace_through_water
from .water_aa import MIN_CONTRAST, aa_scores

MODES = ("plane", "basin")
FAR_FIELDS = ("scene", "infinite", "support")
TABLE_OUTLINES = ("convex", "covered")
MAX_WAVE_FREQUENCY_PER_M = 100.0
"""Wavelengths of water waves are >= ~1 cm (capillary ripples; shorter ones are damped by
viscosity within a period): 100 /m bounds the dominant wave's spatial frequency."""


@register
@dataclass(frozen=True)
class Flood(WeatherConfig):
    """A flood: water at level_m above the scene's ground, with waves, Fresnel reflection and refraction."""

    name: ClassVar[str] = "flood"
    infinite_ok: ClassVar[frozenset] = frozenset({"lobe_sharpness"})
    """Fields that may be inf: a perfectly sharp reflection lobe is a mirror."""

    level_m: float | None = None
    """Height of the mean water surface above the ground plane, metres (negative: below it); None:
    `stages.DEFAULT_LEVEL_M` (0.4 m) above a floor or a scene's lowest surface, and on a table top
    (`ground_reference` "tabletop": its metres rest on an assumed distance, and its cameras are
    under half a metre above it) `stages.TABLETOP_LEVEL_SHARE` of the height of what stands on it."""
    color: tuple[float, float, float] = (0.05, 0.06, 0.045)
    """Linear RGB radiance of the water body itself (what deep or muddy water looks like)."""
    beta_c_per_m: float = 1.5
    """Clearness beta_c of ClimateNeRF Eq. 16 [1/m]: t_c = exp(-beta_c D) over an underwater path D. 0: clear; ~5: muddy."""
    wave_frequency_per_m: float = 0.8
    """Spatial frequency (1 / wavelength) of the dominant wave [1/m]."""
    wave_amplitude_m: float = 0.01
    """Highest crest above the mean level [m] (the sum of all component amplitudes); 0: calm water."""
    wind_dir: tuple[float, ...] = (1.0, 0.4)
    """World (x, y) direction the waves travel toward."""
    n_waves: int = 8
    """Number of directional wave components."""
    lobe_sharpness: float = 1000.0
    """Sharpness lambda of the spherical-Gaussian reflection lobe (Eq. 13); inf: a perfect mirror."""
    lobe_points: int = 17
    """Directions that integrate the reflection lobe: 1 + 4P (1: the mirror ray alone, 5, 9, 13, ...).
    17 shared over 4 x 4 pixel windows (lobe_block, lobe_window) costs 1 + 16 / 16 = 2 reflection
    rays a water pixel and meets issue 16's 5 % relative RMSE against Monte Carlo of the lobe:
    4.74 % (over 2 x 2 windows, 5 rays: 4.26 %; 33 points over 4 x 4, 3 rays: 3.73 %; 9 over
    2 x 2, 3 rays: 5.7 %; ClimateNeRF's 5 at every pixel 11.2 %). `geoweather bench --only
    flood`, rows flood/reflection/* (street demo view, 2000 pixels, 4096-ray reference, lambda =
    1000)."""
    lobe_rule: str = "stratified"
    """How the lobe points are placed (`physics.optics.lobe_rule`): "stratified", equal-mass strata
    of the lobe on a spiral; "climatenerf", ClimateNeRF's 5 sigma points (lobe_points = 5)."""
    ior: float = 1.33
    """Index of refraction of the water."""
    aa_budget: float = 0.005
    """Fraction of the frame's pixels that may get extra samples on or next to water (0: none)."""
    aa_samples: int = 4
    """Extra samples per refined pixel, per side (k x k)."""
    mode: str = "plane"
    """"plane": a water plane over the scene's ground; "basin": only ground below the level connected to the sources."""
    far_field: str | None = None
    """Where the water ends: "scene": at the scene's ground extent (its bounding box on the water
    plane; beyond it rays see what lies past the scene, e.g. sky); "infinite": the plane reaches
    the horizon; "support": over the scene's ground surface alone (the rectangle its up-facing faces
    at the ground's height span, within the box: a table top's); None: resolved at prepare
    (`stages.water_surface`), "scene" where the scene has a floor, "support" on a table top and
    "infinite" where it has none (its level relative to its lowest surface: the box is then the
    subject's, not the ground's). A value given is honoured on any scene."""
    table_outline: str = "convex"
    """On a table top whose capture's own points outline it (`Scene.seen_table`): water stands
    inside "convex", their convex hull (the table reaches at least that far; a non-convex table,
    an L-shaped desk, is wetted in its notch), or "covered", the cells they cover closed by
    table_outline_close spacings (`scene_frame.covered_outline`: the notch stays dry; opt-in, it
    cuts the bible's sparse table by 8 % of its hull, where the table runs on past its points)."""
    table_outline_close: float = TABLE_CLOSE_SPACINGS
    """table_outline "covered": the closing disc's radius, in spacings of the points (gaps up to
    about twice it are table); larger tends to the convex hull. The bible needs 5: its table's
    points lie in two clusters either side of the book, which join between 4.5 and 5 spacings
    (below, the outline keeps the larger, 35-37 % of the hull; review frame-5), so a capture whose
    object hides a wider band of its table needs more."""
    sources_xy: tuple[float, ...] | None = None
    """Basin mode: world (x, y) points the water comes from, as x1,y1,x2,y2,...; None: the scene's border."""
    ground_plane: tuple[float, ...] | None = None
    """Explicit ground plane nx,ny,nz,d (points with n.x = d; n toward the sky); None: fit it from the scene."""
    basin_cell_m: float = 0.25
    """Basin mode: cell size of the ground height map [m]."""
    reflectance: float | None = None
    """Force the Fresnel reflectance R to this value in [0, 1] (1: a mirror); None: exact Fresnel."""
    sigma_interleave: bool = True
    """Share the lobe's side points between the lobe_block x lobe_block pixels of a block: 1 +
    (lobe_points - 1) / lobe_block^2 reflection rays a pixel (2 at the default 17 points over 4 x 4
    blocks), not lobe_points (False: every point at every pixel)."""
    lobe_block: int = 4
    """The side B of the pixel windows that share the lobe's side points (sigma_interleave): each
    pixel traces (lobe_points - 1) / B^2 of them and borrows the rest from the pixels around it
    (groups with no water pixel near are traced once by a pixel of its block); 1: none shared.
    The most: a frame takes the largest side up to it whose B^2 divides lobe_points - 1 (13 points
    share their 12 over 2 x 2) and whose block is not coarse against the lobe
    (`LOBE_BLOCK_MAX_SPREAD`, `lobe_block_for`). Time against error at 17 points (rows
    flood/reflection/stratified_17pts*): 1 x 1 17 rays 3.48 %, 2 x 2 5 rays 4.26 %, 4 x 4 2
    rays 4.74 %."""
    lobe_window: bool = True
    """Each pixel borrows the side points from the pixels of each parity in the lobe_block x
    lobe_block window centred on it (a sliding window: no block edges show, and the sources lie
    nearer on average); False: from its fixed block (visible block edges in the reflections).
    At 4 x 4, 17 points: rel. RMSE 4.74 % (fixed blocks 5.11 %); 33 points 3.73 % (4.34 %)."""
    reuse_frame_shading: bool = True
    """Reflected and refracted rays that hit points the camera sees take the frame's shading of them (False: shade every hit)."""
    interface_scale: int = 1
    """The water's secondary rays (reflection, refraction, their shadows) on every
    interface_scale-th pixel row and column, and filled in between where the grid pixels around a
    pixel agree (`water.CoarseSecondary`: within interface_tolerance, the same wave normal),
    traced at the pixel itself elsewhere; 1: at every pixel (the reference). The anti-aliasing's
    sub-samples always trace their own; a pixel is filled only where its own mirror ray (one
    intersect, no shading) hits the face its grid neighbours' hit, so a reflected pole or frame
    between grid pixels is traced. Measured on ONE view (rows flood/interface_scale/*, bench
    camera 1, 640 x 360, loaded 5.9, one repeat): at 2 and the 2/255 tolerance the flood frame
    casts 1.028x the rays of scale 1 (855k against 832k: the face guard's rays, one per pixel
    it may fill, outweigh the saved secondary rays; before the guard 0.893x, but a thin reflected line broke into dashes,
    74 codes off), relative RMSE on water 4.99 % against 5.06 % off every lobe point at every
    pixel (within noise), no resolvable time (0.37 s both), and the all-four frame is slower at
    2 (process CPU 1.08-1.11x: rain's ripples turn the normals, few pixels fill). Below about
    2/255 the sparse refills cost more rays than scale 1 even without the guard. Hence 1."""
    interface_tolerance: float = 2.0 / 255.0
    """interface_scale > 1: the largest range of the grid pixels' display-encoded radiance (0..1,
    per channel) a pixel between them is filled across; 0: only where they agree exactly."""

    def __post_init__(self) -> None:
        if self.level_m is not None:
            check_finite("flood.level_m", self.level_m)
        set_frozen(self, "color", check_color("flood.color", self.color))
        check_positive("flood.beta_c_per_m", self.beta_c_per_m, allow_zero=True)
        check_range("flood.wave_frequency_per_m", self.wave_frequency_per_m, 0.0, MAX_WAVE_FREQUENCY_PER_M)
        check_positive("flood.wave_amplitude_m", self.wave_amplitude_m, allow_zero=True)
        wind = np.asarray(check_vector("flood.wind_dir", self.wind_dir, 2))
        if not np.linalg.norm(wind) > 0:
            raise ConfigError("flood.wind_dir: zero vector")
        set_frozen(self, "wind_dir", tuple(float(x) for x in wind))
        if int(self.n_waves) != self.n_waves or not 1 <= int(self.n_waves) <= 64:
            raise ConfigError(f"flood.n_waves: must be an integer in 1..64, got {self.n_waves!r}")
        lam = self.lobe_sharpness
        try:
            lam = float(lam)
        except (TypeError, ValueError):
            raise ConfigError(f"flood.lobe_sharpness: expected a number, got {self.lobe_sharpness!r}") from None
        if math.isnan(lam) or lam <= 0:  # inf is allowed: a perfectly sharp lobe, a mirror
            raise ConfigError(f"flood.lobe_sharpness: must be > 0 (inf: a mirror), got {self.lobe_sharpness!r}")
        if self.lobe_rule not in LOBE_RULES:
            raise ConfigError(f"flood.lobe_rule: must be one of {', '.join(LOBE_RULES)}, got {self.lobe_rule!r}")
        k = self.lobe_points
        if isinstance(k, bool) or int(k) != k or not 1 <= int(k) <= 257 or (int(k) - 1) % 4:
            raise ConfigError(f"flood.lobe_points: must be 1 + 4P (1, 5, 9, 13, ... up to 257), got {k!r}")
        if self.lobe_rule == "climatenerf" and int(k) != 5:
            raise ConfigError(f"flood.lobe_points: the climatenerf rule has 5 points, got {k!r}")
        b = self.lobe_block
        if isinstance(b, bool) or int(b) != b or not 1 <= int(b) <= 8:
            raise ConfigError(f"flood.lobe_block: must be an integer in 1..8, got {b!r}")
        set_frozen(self, "lobe_block", int(b))
        g = self.interface_scale
        if isinstance(g, bool) or int(g) != g or not 1 <= int(g) <= 8:
            raise ConfigError(f"flood.interface_scale: must be an integer in 1..8, got {g!r}")
        set_frozen(self, "interface_scale", int(g))
        check_range("flood.interface_tolerance", self.interface_tolerance, 0.0, 1.0)
        check_range("flood.ior", self.ior, 1.0, 3.0)
        check_range("flood.aa_budget", self.aa_budget, 0.0, 1.0)
        if int(self.aa_samples) != self.aa_samples or not 1 <= int(self.aa_samples) <= 8:
            raise ConfigError(f"flood.aa_samples: must be an integer in 1..8, got {self.aa_samples!r}")
        if self.mode not in MODES:
            raise ConfigError(f"flood.mode: must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.far_field is not None and self.far_field not in FAR_FIELDS:
            raise ConfigError(f"flood.far_field: must be one of {', '.join(FAR_FIELDS)} or None, got {self.far_field!r}")
        if self.table_outline not in TABLE_OUTLINES:
            raise ConfigError(f"flood.table_outline: must be one of {', '.join(TABLE_OUTLINES)}, got {self.table_outline!r}")
        check_range("flood.table_outline_close", self.table_outline_close, 0.5, 100.0)  # its grid grows as the square (A4)
        if self.sources_xy is not None:
            src = check_vector("flood.sources_xy", self.sources_xy, len(tuple(self.sources_xy)))
            if len(src) == 0 or len(src) % 2:
                raise ConfigError(f"flood.sources_xy: expected pairs x1,y1,x2,y2,..., got {len(src)} numbers")
            set_frozen(self, "sources_xy", src)
        if self.ground_plane is not None:
            gp = check_vector("flood.ground_plane", self.ground_plane, 4)
            if not np.linalg.norm(gp[:3]) > 0:
                raise ConfigError("flood.ground_plane: zero normal (nx, ny, nz)")
            set_frozen(self, "ground_plane", gp)
        check_positive("flood.basin_cell_m", self.basin_cell_m)
        if self.reflectance is not None:
            check_range("flood.reflectance", self.reflectance, 0.0, 1.0)

    @classmethod
    def climatenerf(cls, **kw) -> "Flood":
        """ClimateNeRF's glossy reflection: its 5 sigma points (supp. Eq. 14) for the lobe."""
        return cls(**{"lobe_rule": "climatenerf", "lobe_points": 5, "lobe_block": 2, **kw})

    def prepare(self, scene: SceneView, cameras: Sequence[Camera], *, seed: int = 0) -> "FloodLayer":
        """The water surface for `scene`, through the pure stages of `weather.flood.stages`."""
        ground, fit, ground_from = stages.ground_plane(self, scene, seed=seed)
        reference = getattr(scene, "ground_reference", "floor")
        # The table's faces, once for its level and its water, and only where either needs them.
        tabletop = reference == "tabletop" and scene.n_faces > 0
        on_table = tabletop and self.far_field in (None, "support")
        faces = None
        if tabletop and (self.level_m is None or on_table):
            faces = stages.support_faces(scene, ground, stages.support_tolerance(scene))
        level, level_from = stages.water_level(self, scene, ground, reference, faces=faces)
        cfg = replace(self, level_m=level)  # the layer (and the viewer's sliders) read the level it stands at
        level_plane = ground.shifted(level)
        field = stages.wave_field(cfg, level_plane, seed=seed)
        wet = wet_map = None
        if self.mode == "basin":
            wet_map = stages.basin_height_map(scene.caster, scene.face_labels, ground, scene.bounds, cell_m=self.basin_cell_m)
            wet = stages.basin_wet(wet_map, level, stages.basin_sources(self.sources_xy, wet_map))
        support = stages.support_water(scene, ground, seed=seed, faces=faces, outline=self.table_outline,
                                       close=self.table_outline_close) if on_table else None
        surface = stages.water_surface(cfg, level_plane, field, scene.bounds, wet=wet, wet_map=wet_map,
                                       has_ground=ground_from is None, support=support)
        return FloodLayer(cfg, surface, ground=ground, fit=fit, ground_from=ground_from, level_from=level_from)


LOBE_BLOCK_MAX_SPREAD = 0.5
"""The widest a block of pixels sharing the lobe's side points may be, in widths of the lobe
(1 / sqrt(lambda), the SG lobe's angular spread): a pixel borrows side points traced up to
B - 1 pixels away, which see the scene shifted by that angle. Measured against a 4096-ray Monte
Carlo of the lobe (lambda = 1000, 17 points): on the street at 640 x 360 a 4 x 4 block spans
0.34 lobe widths (rel. RMSE 4.7 %), at 96 x 54 a 2 x 2 block spans 1.1 widths (8.7 %) and
4 x 4 2.3 (14 %), where every point at every pixel is 3.8 %. Coarser pixels take smaller
blocks (`lobe_block_for`), down to 1 x 1."""


def lobe_block_for(cfg: "Flood", pixel_rad: float) -> int:
    """The block side a frame whose pixels subtend pixel_rad radians uses: cfg.lobe_block, or the
    largest smaller side that divides the lobe's side points and spans at most
    LOBE_BLOCK_MAX_SPREAD lobe widths; a mirror (nothing shared) keeps cfg.lobe_block."""
    b = int(cfg.lobe_block)
    lam = float(cfg.lobe_sharpness)
    sides = int(cfg.lobe_points) - 1
    if sides == 0 or not math.isfinite(lam) or pixel_rad <= 0:
        return b
    width = 1.0 / math.sqrt(lam)
    while b > 1 and (b * pixel_rad > LOBE_BLOCK_MAX_SPREAD * width or sides % (b * b)):
        b -= 1
    return b


def _pixel_rad(camera) -> float:
    """The angle one pixel subtends at the image centre, radians."""
    return 1.0 / float(max(camera.fx, camera.fy))


def seen_distance(buf: FrameBuffers) -> np.ndarray:
    """(N,) how far each primary ray sees: its mesh hit, and where it missed the mesh, the
    frame's depth (what the appearance shows past the mesh: a field scene's outer shell; inf
    where that is the sky), so the water is not drawn through a wall seen only as the shell."""
    return np.where(buf.hits.hit, buf.hits.t, buf.depth)


class FloodLayer(WeatherLayer):
    """A prepared flood: the water surface and where it stands; frames never mutate it."""

    def __init__(self, config: Flood, surface: WaterSurface, *, ground: Plane, fit=None, ground_from: str | None = None,
                 level_from: str = "given"):
        self.config = config
        self.level_from = level_from
        """How the level was chosen (`stages.water_level`): "given", or the default and why."""
        self.name = config.name
        self.surface = surface
        self.ground = ground
        self.fit = fit
        self.ground_from = ground_from
        """Where the ground came from when neither fitted nor given (the scene frame's z = 0)."""

    def apply_interface(self, ctx: FrameContext, buf: FrameBuffers) -> AARequest | None:
        """Replace what primary rays see where they meet the water (or start under it); -> the
        water's anti-aliasing scores (`water_aa`), for the compositor's anti-aliasing stage to
        resample (None: no water in view, no budget, or these are its sub-samples already)."""
        cfg = self.config
        sub = ctx.subsamples
        frame = buf if sub is None else sub.parent  # the frame whose shading secondary rays reuse
        screen = None
        if cfg.reuse_frame_shading:
            shaded = frame.rgb if frame.surface_rgb is None else frame.surface_rgb
            screen = ScreenCache(ctx.camera, shaded, frame.hits.point, frame.hits.normal, frame.hits.hit)
        pixel_rad = _pixel_rad(ctx.camera) / (1 if sub is None else sub.k)  # a sub-pixel's footprint
        il = None
        if cfg.sigma_interleave:
            b = lobe_block_for(cfg, pixel_rad)
            il = (Interleave.image(buf.h, buf.w, b, window=cfg.lobe_window) if sub is None
                  else Interleave.subpixels(len(sub.pixels), sub.k, b))
        coarse = None
        if sub is None and cfg.interface_scale > 1:
            g = cfg.interface_scale
            coarse = CoarseSecondary(buf.h, buf.w, g, float(cfg.interface_tolerance),
                                     block=lobe_block_for(cfg, g * pixel_rad) if cfg.sigma_interleave else None,
                                     window=cfg.lobe_window)
        tracer = ctx.tracer
        mirrored = getattr(tracer.scene.appearance, "mirrored_view", None)
        # the scene renders its own reflection (`contracts.MirroredAppearance`: a splat), for calm
        # water, where the mirrored view is exact: on waves it colours about half the reflected rays,
        # no better than the baked colours (bench splat/reflection/waves/*), for a second splat render
        # (1M Gaussians: 0.76 against 1.32 fps for the whole flood frame)
        if mirrored is not None and self.surface.field.max_height == 0.0:
            plane = self.surface.level_plane
            tracer = mirrored(tracer, ctx.camera, plane.normal, plane.offset)
        res = trace_through_water(tracer, self.surface, buf.origins, buf.dirs, buf.hits, buf.rgb, ctx.t,
                                  interleave=il, screen=screen, ripples=self._ripples(ctx.tracer.layers),
                                  pixel_rad=pixel_rad, coarse=coarse, seen_t=seen_distance(buf))
        if not res.through.any():  # no water in view: nothing more to do
            return None
        buf.rgb = res.rgb
        buf.depth = np.where(res.surface, res.depth, buf.depth).astype(np.float32, copy=False)
        buf.labels = np.where(res.surface, np.uint8(WATER), buf.labels).astype(np.uint8, copy=False)
        # A new array: buf.media_dist may share memory with buf.hits.t.
        buf.media_dist = res.media_dist
        buf.mask("water")[res.through] = 1.0
        return self._aa_request(buf, res) if sub is None else None

    def _aa_request(self, buf: FrameBuffers, res) -> AARequest | None:
        """Pixels on or next to water whose contrast or normal change asks for k x k sub-samples,
        up to aa_budget of the frame."""
        k = int(self.config.aa_samples)
        budget = int(self.config.aa_budget * buf.n)
        if k <= 1 or budget == 0:
            return None
        h, w = buf.h, buf.w
        score = aa_scores(buf.rgb.reshape(h, w, 3), res.through.reshape(h, w), res.normals.reshape(h, w, 3))
        return AARequest(score.reshape(-1), budget, k, MIN_CONTRAST)

    def replaced_rays(self, origins, dirs, hits, t: float) -> np.ndarray:
        """Rays from the air that meet the water before their scene hit (`water.surface_depth`):
        trace_through_water replaces their colour whole."""
        from .water import surface_depth

        return surface_depth(self.surface, origins, dirs, hits.t, t)[0]

    def interface_depth_labels(self, ctx, buf) -> None:
        """`apply_interface`'s depth, labels and water mask without its colour: where primary
        rays show the water surface (`water.surface_depth`), no reflected or refracted ray."""
        from .water import surface_depth

        surf, s = surface_depth(self.surface, buf.origins, buf.dirs, seen_distance(buf), ctx.t)
        if not surf.any():  # no water in view
            return
        buf.depth = np.where(surf, s, buf.depth).astype(np.float32)
        buf.labels = np.where(surf, np.uint8(WATER), buf.labels).astype(np.uint8)

    def _ripples(self, layers):
        """The ripples the frame's other layers raise on this water (rain's rings), summed:
        callable (points (M, 3), t) -> (M, 3) height gradient, or None when none does."""
        others = [layer for layer in layers if layer is not self
                  and type(layer).water_ripples is not WeatherLayer.water_ripples]
        if not others:
            return None

        def ripples(points: np.ndarray, t: float, footprint_m: np.ndarray) -> np.ndarray | None:
            grads = [g for g in (layer.water_ripples(points, t, footprint_m) for layer in others) if g is not None]
            return sum(grads[1:], grads[0]) if grads else None

        return ripples

    def submerged(self, points: np.ndarray, t: float) -> np.ndarray:
        """(N,) bool: points below the wavy surface at time t, where water stands."""
        s = self.surface
        e1, e2, n = s.frame
        p = np.asarray(points, np.float64).reshape(-1, 3) - s.level_plane.origin
        h = p @ n
        crest = height(s.field, np.stack([p @ e1, p @ e2], 1), t) if s.field.max_height > 0 else 0.0
        return (h < crest) & s.is_wet(points)

    def describe(self) -> dict:
        s = self.surface
        out = {
            "mode": self.config.mode,
            "ground_normal": [float(x) for x in self.ground.normal],
            "ground_offset_m": float(self.ground.offset),
            "ground_from": self.ground_from or ("config" if self.fit is None else f"ransac:{self.fit.method}"),
            "water_level_offset_m": float(s.level_plane.offset),
            "level_m": float(self.config.level_m),
            "level_from": self.level_from,
            "wave_components": int(len(s.field.amplitude)),
            "max_wave_height_m": s.field.max_height,
            "water_extent": ("to the horizon" if s.extent is None else
                             f"{s.extent_from} on the water plane (plane coordinates, metres): "
                             f"{np.round(s.extent, 3).tolist()}"),
        }
        if self.fit is not None:
            out["fit_inlier_fraction"] = self.fit.inlier_fraction
            out["fit_points"] = self.fit.n_points
        if s.wet is not None:
            out["wet_fraction"] = float(s.wet.mean())
        if s.outline is not None:  # the wet cells are the mesh's; water stands inside this outline too
            out["table_outline"] = (f"water also stands inside the table's {'convex' if s.outline_convex else 'covered'} "
                                    f"outline from its capture's own points "
                                    f"({len(s.outline)} vertices, plane coordinates): {np.round(s.outline, 3).tolist()}")
        return out
