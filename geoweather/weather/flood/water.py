"""Light through a water surface: where rays meet it, and what they see there.

`WaterSurface` is the prepared surface (a plane, waves on it, and in basin mode the map of where
water stands). `trace_through_water` is the per-ray pipeline the flood layer runs on primary rays
(and on the extra sub-pixel rays of adaptive anti-aliasing):

* a ray from the air meeting the surface before the scene sees R L_reflected + (1 - R) L_refracted
  (Fresnel, ClimateNeRF supp. Eq. 15); the reflection integrates the SG lobe (Eq. 13) with its 5
  sigma-point rays (Eq. 14), each traced and shaded like a primary ray with fog on its segment;
  the refraction blends the refracted ray's scene colour with the water colour by
  t_c = exp(-beta_c D) over its underwater length D (Eq. 16);
* a ray starting under the water (a submerged camera) is attenuated the same way over its
  underwater length, and where it meets the surface from below it sees the mirror of the
  underwater scene and, inside Snell's window, the refracted air (total internal reflection
  beyond the critical angle).

Two measured economies, each with the exact path beside it (`geoweather bench --only flood`):
`Interleave` shares the lobe's side points between the pixels of B x B windows (`Flood.lobe_block`;
17 points over 4 x 4 pixels: 2 reflection rays a water pixel, 4.7 % relative RMSE against Monte
Carlo over the lobe; over 2 x 2, 5 rays, 4.3 %), and `ScreenCache` lets a
secondary ray that lands on a point the camera sees directly take the frame's own shading of
that point (exact for the mesh's Lambertian appearance, up to the pixel grid).

The default path is fused (measured against the Embree floor of its rays in `geoweather bench
--only flood`, rows flood/interface/*): one kernel crosses every primary ray with the surface
(`WaterSurface.cross`; `_reference.cross` its reference), one writes each surface point's mirror,
own-side and refracted rays where Embree reads them, they are traced and shaded as one batch
(the tracer's fused shading answers misses with the sky and skips screen-reused rays), and one
kernel combines them (`_shade_from_above_fused`; `shade_from_above(fused=False)` its reference).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ...contracts import RayQueries
from ...conventions import LABELS, RAY_OFFSET_FACTOR, linear_to_srgb
from ...geometry.planes import Plane, inside_convex, inside_polygon
from ...physics import optics, waves
from ...rays import Hits, spawn_ray
from ..base import shade_seen

if TYPE_CHECKING:  # pragma: no cover
    from ...cameras import Camera
    from ...geometry.basin import HeightMap

WATER = LABELS["water"]


@dataclass(frozen=True)
class WaterOptics:
    """The surface's optical controls: linear RGB `color` of the water body, extinction
    `beta_c_per_m` (Eq. 16), index of refraction, SG `lobe_sharpness` (inf: a mirror),
    `reflectance` (None: exact Fresnel; a number forces R), and the lobe's quadrature:
    `lobe_points` directions by `lobe_rule` (`optics.lobe_rule`)."""

    color: np.ndarray
    beta_c_per_m: float
    ior: float
    lobe_sharpness: float
    reflectance: float | None = None
    lobe_points: int = 17
    lobe_rule: str = "stratified"

    @property
    def rule(self) -> optics.LobeRule:
        """The quadrature of the reflection lobe (`optics.lobe_rule`)."""
        return optics.lobe_rule(self.lobe_sharpness, points=self.lobe_points, rule=self.lobe_rule)


@dataclass(frozen=True)
class WaterSurface:
    """Water at height `level_plane` (the mean surface, normal toward the air) with `field`'s
    waves on it; `wet` (a HeightMap-shaped bool grid: basin mode, or a table top's cells) limits where it stands."""

    level_plane: Plane
    field: waves.WaveField
    optics: WaterOptics
    wet: np.ndarray | None = None
    wet_map: "HeightMap | None" = None  # the HeightMap `wet` is indexed by
    wet_outside: bool = False  # whether water stands outside the map (a flood from the border)
    extent: np.ndarray | None = None  # (2, 2) plane-coordinate min/max corners where water may stand; None: unbounded
    extent_from: str = "the scene's box"  # what `extent` is, for describe()
    outline: np.ndarray | None = None
    """(K, 2) plane coordinates of a polygon (convex unless outline_convex is False) where water stands too, tested exactly at each
    point (a table top's outline from its capture's own points, `stages.seen_outline`): its rim is
    the polygon's side, not a staircase of `wet`'s cells (review table-8)."""
    outline_convex: bool = True
    """Whether `outline` is convex (`inside_convex`) or any simple polygon (`inside_polygon`)."""

    @property
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e1, e2 = self.level_plane.frame()
        return e1, e2, self.level_plane.normal

    def to_plane(self, points: np.ndarray, dirs: np.ndarray):
        """World points (N, 3) and dirs (N, 3) -> plane coords xy (N, 2), height (N,), dir xy (N, 2), dir height (N,)."""
        frame = np.stack(self.frame)  # rows e1, e2, n
        pts = np.asarray(points)
        if pts.ndim == 2 and pts.strides[0] == 0:  # one shared origin (a camera): once
            p = np.broadcast_to((pts[0].astype(np.float64) - self.level_plane.origin) @ frame.T, pts.shape)
        else:
            p = np.einsum("ij,kj->ik", np.asarray(pts, np.float64) - self.level_plane.origin, frame)
        d = np.einsum("ij,kj->ik", np.asarray(dirs, np.float64), frame)
        return p[:, :2], p[:, 2], d[:, :2], d[:, 2]

    def normals_at(self, points: np.ndarray, t: float) -> np.ndarray:
        """Unit surface normals (N, 3) float32 toward the air at surface points (N, 3)."""
        e1, e2, n = self.frame
        p = np.asarray(points, np.float64) - self.level_plane.origin
        _, grad = waves.height_and_gradient_fast(self.field, np.stack([p @ e1, p @ e2], 1), t)
        return waves.normals_from_gradient(grad, e1, e2, n)

    @property
    def bounded(self) -> bool:
        """Whether water stands only in places (a basin's wet cells, or the scene's extent)."""
        return self.wet is not None or self.extent is not None

    def is_wet(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: whether water stands at these surface points: inside the extent (if any)
        and, in basin mode or on a table top, on a wet cell (or outside the map for a flood from the border)."""
        n = len(points)
        out = np.ones(n, bool)
        if self.extent is not None and n:
            e1, e2, _ = self.frame
            rel = np.asarray(points, np.float64) - self.level_plane.origin
            xy = np.stack([rel @ e1, rel @ e2], 1)
            out &= ((xy >= self.extent[0]) & (xy <= self.extent[1])).all(1)
        if self.wet is None:
            return out
        i, j, inside = self.wet_map.cell_of(self.wet_map.plane_coords(points))
        return out & (np.where(inside, self.wet[i, j], self.wet_outside) | self._in_outline(points))

    def _in_outline(self, points: np.ndarray) -> np.ndarray | bool:
        """(N,) bool: points (N, 3) inside `outline` along the plane (False where there is none)."""
        if self.outline is None:
            return False
        e1, e2, _ = self.frame
        rel = np.asarray(points, np.float64) - self.level_plane.origin
        q = np.stack([rel @ e1, rel @ e2], 1)
        return inside_convex(q, self.outline) if self.outline_convex else inside_polygon(q, self.outline)

    def wet_rows(self, points: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """`is_wet(points[rows])` (J,) bool for rows (J,) of points (N, 3) float32: the extent
        test in one kernel over the rows (`_water_kernels.inside_extent`, no gathered copy), the
        basin map (if any) on the rows inside it."""
        from ._water_kernels import inside_extent

        rows = np.ascontiguousarray(rows, np.int64)
        if self.extent is None or not len(rows):
            return self.is_wet(points[rows])
        e1, e2, _ = self.frame
        out = np.empty(len(rows), np.bool_)
        f64 = lambda x: np.ascontiguousarray(x, np.float64)  # noqa: E731
        inside_extent(rows, np.ascontiguousarray(points, np.float32), f64(self.level_plane.origin), f64(e1), f64(e2),
                      f64(self.extent[0]), f64(self.extent[1]), out)
        if self.wet is None:
            return out
        k = np.flatnonzero(out)
        i, j, on_map = self.wet_map.cell_of(self.wet_map.plane_coords(points[rows[k]]))
        out[k] = np.where(on_map, self.wet[i, j], self.wet_outside) | self._in_outline(points[rows[k]])
        return out

    def crossings(self, origins: np.ndarray, dirs: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (N,) to where each ray crosses the surface (inf: none), (N,) whether each
        ray starts above it (in the air), and the unit surface normals (N, 3) there."""
        oxy, oh, dxy, dh = self.to_plane(origins, dirs)
        s, above, grad = waves.intersect(self.field, oxy, oh, dxy, dh, t, with_gradient=True)
        e1, e2, n = self.frame
        if self.field.max_height == 0.0:  # calm water: the plane's normal everywhere
            return s, above, np.broadcast_to(n.astype(np.float32), (len(s), 3)).copy()
        return s, above, waves.normals_from_gradient(grad, e1, e2, n)

    def cross(self, origins: np.ndarray, dirs: np.ndarray, hit_t: np.ndarray, t: float) -> "WaterCrossings":
        """Every ray against the surface in one fused kernel (`_water_kernels.water_crossings`):
        which may meet it before its scene hit at distances hit_t (N,), where it crosses, the
        normal and the point there. origins (N, 3) (a broadcast view: one shared centre) or (3,),
        dirs (N, 3) unit. `_reference.cross` is its reference."""
        from ._water_kernels import CrossingSolve, CrossingsOut, PlaneFrame, RayBatch, WaveArrays, water_crossings

        n = len(dirs)
        org = np.asarray(origins, np.float32).reshape(-1, 3)
        if org.shape[0] > 1 and org.strides[0] == 0:  # one shared origin (a camera): once
            org = org[:1]
        org = np.ascontiguousarray(org)
        f = self.field
        a = float(f.max_height)
        e1, e2, nrm = (np.ascontiguousarray(v, np.float64) for v in self.frame)
        p0 = np.ascontiguousarray(self.level_plane.origin, np.float64)
        h0 = np.zeros(0)
        if org.shape[0] == 1 and a > 0:  # the height under a shared origin, once
            r = org[0].astype(np.float64) - p0
            h0 = waves.height(f, np.array([[r @ e1, r @ e2]]), t)
        out = WaterCrossings(np.empty(n, np.bool_), np.empty(n), np.empty(n, np.bool_), np.empty(n, np.bool_),
                             np.empty((n, 3), np.float32), np.empty((n, 3), np.float32))
        f64 = lambda x: np.ascontiguousarray(x, np.float64)  # noqa: E731
        water_crossings(RayBatch(org, np.ascontiguousarray(dirs, np.float32), np.ascontiguousarray(hit_t, np.float32)),
                        PlaneFrame(p0, e1, e2, nrm),
                        WaveArrays(f64(f.k.reshape(-1, 2)), f64(f.amplitude), f64(f.omega), f64(f.phase)),
                        CrossingSolve(h0, float(t), int(waves.NEWTON_STEPS), a, float(waves.scan_step(f)) if a > 0 else 1.0),
                        CrossingsOut(out.cand, out.s, out.in_air, out.meets, out.normal, out.point))
        return out



@dataclass(frozen=True)
class WaterCrossings:
    """Where N rays meet the water (`WaterSurface.cross`). cand (N,) bool: the ray may meet the
    surface before its scene hit or starts at or below the highest crest (no other ray is
    looked at further); s (N,) float64 distance to the first crossing (inf: none); in_air (N,)
    bool: the ray starts above the surface (True for non-candidates, above the slab); meets (N,)
    bool: the crossing lies in front of the scene hit; normal (N, 3) float32 unit surface normal
    toward the air at the crossing (0 where no crossing); point (N, 3) float32 the crossing
    point where it meets, else the ray's origin."""

    cand: np.ndarray
    s: np.ndarray
    in_air: np.ndarray
    meets: np.ndarray
    normal: np.ndarray
    point: np.ndarray


@dataclass(frozen=True)
class Interleave:
    """Interleaved lobe points (Keller & Heidrich's interleaved sampling): each ray traces the
    lobe centre and the one group of side points its `parity` (N,) in 0..B^2 - 1 names (the
    parities tile the image in B x B blocks, block (N,) int64 ids), and takes the other groups
    from rays nearby that traced them from their own surface points. Which rays: with `pixel`
    (an image's rays: their row-major pixel in height x width), the ray of each parity in the
    B x B window centred on the ray (`_water_kernels.interleave_window_sources`: a sliding
    window, so no block edges show, and sources on average nearer than in a fixed block); else
    (the anti-aliasing's sub-pixels) its block-mates. A group with no source nearby (the water's
    edge, an occluder) is traced once for the block by one of its rays (`_interleave_fill_missing`).
    1 + (points - 1) / B^2 reflection rays a pixel plus those, instead of `points`; `block_size`
    B = 1: no sharing."""

    block: np.ndarray
    parity: np.ndarray
    block_size: int = 2
    pixel: np.ndarray | None = None
    height: int = 0
    width: int = 0

    @property
    def groups(self) -> int:
        """B^2: the parities of a block, the groups the lobe's side points are dealt into."""
        return int(self.block_size) ** 2

    def take(self, idx: np.ndarray) -> "Interleave":
        return self.gathered(idx, self.block[idx], self.parity[idx])

    def gathered(self, idx: np.ndarray, block: np.ndarray, parity: np.ndarray) -> "Interleave":
        """The interleave of rays idx, whose block and parity are already gathered."""
        pixel = None if self.pixel is None else self.pixel[idx]
        return Interleave(block, parity, self.block_size, pixel, self.height, self.width)

    @classmethod
    def image(cls, h: int, w: int, block_size: int = 2, *, window: bool = True) -> "Interleave":
        """B x B pixel blocks of an h x w image (row-major rays); window: each ray's sources in
        the window around it (False: in its fixed block)."""
        block, parity = _image_blocks(int(h), int(w), int(block_size))
        pixel = _image_pixels(int(h) * int(w)) if window else None
        return cls(block, parity, int(block_size), pixel, int(h), int(w))

    @classmethod
    def subpixels(cls, n_pixels: int, k: int, block_size: int = 2) -> "Interleave":
        """B x B blocks inside each pixel's k x k sub-sample grid (never across pixels), for the
        anti-aliasing stage's layout (`contracts.SubSamples`: k rows of n_pixels k x k tiles)."""
        b = int(block_size)
        kb = (k + b - 1) // b
        r, rest = np.divmod(np.arange(n_pixels * k * k), n_pixels * k)
        pix, c = np.divmod(rest, k)
        return cls(pix * kb * kb + (r // b) * kb + c // b, (r % b) * b + c % b, b)


SOURCE_DTYPE = np.int32
"""The interleave's source table (M, B^2) (`_interleave_sources`): ray ids and -1 - j for the
j-th missing group, both far inside int32 for any frame (2^31 rays); half the bytes of int64
for the three kernels that write and read its 16 entries a water pixel."""


@lru_cache(maxsize=4)
def _image_pixels(n: int) -> np.ndarray:
    """0..n - 1 (read-only, cached): an image's rays are its pixels."""
    pixel = np.arange(n, dtype=np.int64)
    pixel.flags.writeable = False
    return pixel


@lru_cache(maxsize=4)
def _image_blocks(h: int, w: int, b: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Block ids and parities of an h x w image's b x b blocks, cached (read-only): a camera
    path keeps its resolution."""
    r, c = np.divmod(np.arange(h * w), w)
    block, parity = (r // b) * ((w + b - 1) // b) + c // b, (r % b) * b + c % b
    block.flags.writeable = False
    parity.flags.writeable = False
    return block, parity


@dataclass(frozen=True)
class ScreenCache:
    """The frame's own primary hits, for secondary rays to reuse (screen-space reuse of shading,
    not of geometry: every ray is still traced with Embree): a reflected or refracted ray that
    lands on a point the camera sees directly takes that pixel's radiance instead of shading
    the point again. Exact for view-independent appearance (the mesh's Lambertian shading) up
    to the pixel grid; other hits are shaded. camera: at the buffers' resolution;
    rgb (H*W, 3) primary radiance before interfaces and media; points (H*W, 3) primary hit
    points; normals (H*W, 3) their geometric normals; hit (H*W,) bool."""

    camera: "Camera"
    rgb: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    hit: np.ndarray


# A reused pixel's hit point must lie within this many of its footprints of the secondary hit,
REUSE_FOOTPRINTS = 1.0
# on a surface facing the same way (not across an edge of the mesh: |cos| between the normals).
REUSE_MIN_NORMAL_COS = 0.999
# Footprints of surfaces seen at grazing angles stretch by 1/cos, up to this factor.
MAX_FOOTPRINT_STRETCH = 10.0


@dataclass
class WaterResult:
    """Per-ray outcome of `trace_through_water` for N rays.

    rgb (N, 3) radiance at the camera end of the first segment after the water (before camera
    media); surface (N,) bool: the ray shows the water surface (label, depth); depth (N,);
    through (N,) bool: the ray's light passed through water (mask); media_dist (N,): the length
    of the ray's first segment in air (0 when it starts under water).
    """

    rgb: np.ndarray
    surface: np.ndarray
    depth: np.ndarray
    through: np.ndarray
    media_dist: np.ndarray
    normals: np.ndarray  # (N, 3) surface normal where `surface`, else 0


def plane_extent(plane: Plane, bounds: np.ndarray) -> np.ndarray:
    """The (2, 3) box `bounds` (min, max corners) on `plane`: min/max (2, 2) of its 8 corners'
    coordinates along the plane's frame (e1, e2), relative to the plane's origin."""
    e1, e2 = plane.frame()
    lo, hi = np.asarray(bounds, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    rel = corners - plane.origin
    xy = np.stack([rel @ e1, rel @ e2], 1)
    return np.stack([xy.min(0), xy.max(0)])


def water_candidates(surface: WaterSurface, origins: np.ndarray, dirs: np.ndarray, hit_t: np.ndarray) -> np.ndarray:
    """Cheap test before any water work: (N,) bool of rays that may meet the water before their
    scene hit, or start in it. The slab |height - level| <= max wave height bounds the surface."""
    n = surface.level_plane.normal.astype(np.float32)
    off = np.float32(surface.level_plane.offset)
    if origins.ndim == 2 and origins.strides[0] == 0:  # one shared origin (a broadcast view)
        oh = np.float32(origins[0] @ n - off)
    else:
        oh = np.einsum("ij,j->i", origins, n) - off
    dh = np.einsum("ij,j->i", dirs, n)
    a = np.float32(surface.field.max_height)
    starts_low = oh <= a  # at or below the highest crest: may be under water
    with np.errstate(divide="ignore", invalid="ignore"):
        s_top = np.where(dh < -waves.PARALLEL_DN, (oh - a) / -dh, np.inf)
    return starts_low | (s_top < hit_t)


def trace_through_water(tracer: RayQueries, surface: WaterSurface, origins: np.ndarray, dirs: np.ndarray, hits: Hits,
                        rgb: np.ndarray | None, t: float, *, interleave: Interleave | None = None,
                        screen: ScreenCache | None = None, ripples=None, pixel_rad: float = 0.0,
                        coarse: CoarseSecondary | None = None, seen_t: np.ndarray | None = None) -> WaterResult:
    """Run the water optics for N rays with their scene `hits` and scene radiance `rgb` (N, 3).
    seen_t (N,): how far each ray sees (hits.t, or nearer than inf where a ray that missed the
    mesh shows what the appearance places past it: a field scene's outer shell); water behind it
    is hidden. None: hits.t.

    origins (N, 3) (may be a broadcast view), dirs (N, 3) unit. Rays the water does not touch
    keep their rgb and hit depth. rgb None: the rays' scene hits are shaded here, only where the
    pixel needs them (not under a water surface seen from the air). interleave: share sigma
    points between neighbouring rays; screen: reuse the frame's shading for refraction.
    ripples: callable (points (M, 3), t, footprint_m (M,)) -> (M, 3) world height gradient or
    None (another weather's rings, `WeatherLayer.water_ripples`), asked only at the crossings
    seen from the air, with the footprint on the water of a ray's pixel of pixel_rad radians.
    coarse: the rays are a frame's pixels (row-major) and the water's secondary rays are traced
    on its coarser grid and filled in between (`CoarseSecondary`); None: at every pixel.
    """
    n = len(dirs)
    if coarse is not None and coarse.scale > 1 and n != coarse.height * coarse.width:
        raise ValueError(f"trace_through_water: coarse is for a {coarse.height} x {coarse.width} frame "
                         f"but dirs has {n} rays (coarse needs the frame's pixels, row-major)")
    out_rgb = np.zeros((n, 3), np.float32) if rgb is None else np.array(rgb, np.float32, copy=True)
    seen = hits.t if seen_t is None else seen_t
    depth = seen.astype(np.float32, copy=True)
    media = seen.astype(np.float32, copy=True)
    surf = np.zeros(n, bool)
    through = np.zeros(n, bool)
    normals = np.zeros((n, 3), np.float32)
    dirs = np.ascontiguousarray(dirs, np.float32)
    x = surface.cross(origins, dirs, seen, t)
    # where water stands at the crossing (inside the scene's extent; on wet cells, basin mode),
    # asked only of the rays that meet the surface (most rays of a frame do not)
    wet = x.meets
    if surface.bounded:
        wet = x.meets.copy()
        im = np.flatnonzero(wet)
        wet[im] = surface.wet_rows(x.point, im)

    # --- rays from the air that meet the surface ---------------------------------------------
    ia = np.flatnonzero(x.in_air & wet)
    if len(ia):
        from ._water_kernels import gather_surface_rays, scatter_surface_rays

        m = len(ia)
        p, d, nrm = (np.empty((m, 3), np.float32) for _ in range(3))
        blk, par = np.empty(m, np.int64), np.empty(m, np.int64)
        none = np.zeros(0, np.int64)
        gather_surface_rays(ia, x.point, dirs, x.normal, none if interleave is None else np.ascontiguousarray(interleave.block, np.int64),
                            none if interleave is None else np.ascontiguousarray(interleave.parity, np.int64), p, d, nrm, blk, par)
        il = None if interleave is None else interleave.gathered(ia, blk, par)
        if ripples is not None:
            nrm = rippled_normals(nrm, ripples(p, t, pixel_footprint(x.s[ia], d, nrm, pixel_rad)))
        if coarse is not None and coarse.scale > 1:
            lit = shade_from_above_coarse(tracer, surface, p, d, nrm, ia, coarse, interleave=il, screen=screen)
        else:
            lit = shade_from_above(tracer, surface, p, d, nrm, interleave=il, screen=screen)
        scatter_surface_rays(ia, np.ascontiguousarray(lit, np.float32), x.s, x.normal, out_rgb, surf, through, depth, media,
                             normals)
    ob = np.broadcast_to(origins, dirs.shape)
    if rgb is None:  # shade the scene hits the water does not replace (the water's are known)
        out_rgb = tracer.shade_hits(ob, dirs, hits, known=surf, out=out_rgb)

    # --- rays that start under the water -----------------------------------------------------
    # (the origin's own cell decides whether a submerged origin is in standing water, basin mode)
    under = ~x.in_air
    if surface.bounded and under.any():
        iu = np.flatnonzero(under)
        under[iu] = surface.is_wet(np.ascontiguousarray(ob[iu], np.float32))
    ib = np.flatnonzero(under)
    if len(ib):
        opt = surface.optics
        sb = wet[ib]  # these reach the surface from below before the scene
        seg = np.where(sb, x.s[ib], seen[ib].astype(np.float64))  # length of the underwater camera segment
        lit = out_rgb[ib]
        bs = np.flatnonzero(sb)
        if len(bs):
            nrm = x.normal[ib[bs]]
            lit[bs] = shade_from_below(tracer, surface, x.point[ib[bs]], dirs[ib[bs]], nrm)
            normals[ib[bs]] = nrm
        out_rgb[ib] = attenuate_in_water(lit, seg, opt)
        surf[ib] = sb
        through[ib] = True
        depth[ib] = np.where(sb, x.s[ib], depth[ib])
        media[ib] = 0.0  # under water the water's attenuation replaces the air's media
    return WaterResult(out_rgb, surf, depth, through, media, normals)


def surface_depth(surface: WaterSurface, origins: np.ndarray, dirs: np.ndarray, hit_t: np.ndarray,
                  t: float) -> tuple[np.ndarray, np.ndarray]:
    """Which of N rays show the water surface, and where: `trace_through_water`'s `surface` and
    `depth` there, from the crossings alone (no secondary rays). origins (N, 3) (a broadcast
    view) or (3,), dirs (N, 3) unit, hit_t (N,) scene hit distances. -> (surface (N,) bool,
    distance (N,) float64 to the crossing, inf where none)."""
    dirs = np.ascontiguousarray(dirs, np.float32)
    x = surface.cross(origins, dirs, hit_t, t)
    wet = x.meets
    if surface.bounded:
        wet = x.meets.copy()
        im = np.flatnonzero(wet)
        wet[im] = surface.wet_rows(x.point, im)
    shows = wet & x.in_air
    under = ~x.in_air  # a submerged origin sees the surface from below where it meets it
    if surface.bounded and under.any():
        ob = np.broadcast_to(np.asarray(origins, np.float32).reshape(-1, 3), dirs.shape)
        iu = np.flatnonzero(under)
        under[iu] = surface.is_wet(np.ascontiguousarray(ob[iu], np.float32))
    shows |= wet & under
    return shows, np.where(shows, x.s, np.inf)


FOOTPRINT_MIN_COS = 0.05
"""A pixel's footprint on the water grows as 1 / sqrt(cos) of the incidence (the geometric
mean of its two axes); at grazing incidence it is bounded at this cosine (~87 degrees)."""


def pixel_footprint(dist: np.ndarray, dirs: np.ndarray, normals: np.ndarray, pixel_rad: float) -> np.ndarray:
    """Footprint (M,) metres of a pixel subtending pixel_rad radians on the water at distance
    dist (M,) along unit dirs (M, 3), the surface normals (M, 3): the geometric mean of its
    across (dist x pixel_rad) and along (that / cos) axes."""
    cos = np.abs(np.einsum("ij,ij->i", np.asarray(dirs, np.float64), np.asarray(normals, np.float64)))
    return np.asarray(dist, np.float64) * pixel_rad / np.sqrt(np.maximum(cos, FOOTPRINT_MIN_COS))


def rippled_normals(normals: np.ndarray, grad: np.ndarray | None) -> np.ndarray:
    """Unit normals (M, 3) float32 of the waves tilted by a ripple height's world gradient grad
    (M, 3) (tangent to the water): n' = normalize(n - grad), the normal of the surface h_waves +
    h_ripples to first order in the ripples' slope (a ring's peak slope is ~0.1). None: as is.
    One parallel pass (`_water_kernels.rippled_normals`, float64 as numpy's);
    `_reference.rippled_normals` is its definition."""
    if grad is None:
        return normals
    from ._water_kernels import rippled_normals as kernel

    g = np.ascontiguousarray(grad, np.float64).reshape(-1, 3)
    if len(g) != len(normals):  # the kernel reads a row of each per normal
        raise ValueError(f"rippled_normals: {len(g)} gradient rows for {len(normals)} normals")
    out = np.empty((len(normals), 3), np.float32)
    kernel(np.ascontiguousarray(normals, np.float32), g, out)
    return out


def attenuate_in_water(radiance: np.ndarray, dist: np.ndarray, opt: WaterOptics) -> np.ndarray:
    """L t_c + c (1 - t_c), t_c = exp(-beta_c D) (ClimateNeRF supp. Eq. 16). radiance (N, 3),
    dist (N,) metres; an infinite path (a ray leaving the scene under water) sees only the water
    colour, even in perfectly clear water (no 0 * inf)."""
    dist = np.asarray(dist, np.float64)
    fin = np.isfinite(dist)
    tc = np.where(fin, np.exp(-opt.beta_c_per_m * np.where(fin, dist, 0.0)), 0.0).astype(np.float32)[:, None]
    return (radiance * tc + opt.color * (1.0 - tc)).astype(np.float32)


def _reflectance(opt: WaterOptics, cos_i: np.ndarray) -> np.ndarray:
    if opt.reflectance is not None:
        return np.full(len(cos_i), opt.reflectance, np.float32)
    return optics.fresnel_dielectric(cos_i, opt.ior).astype(np.float32)


def radiance_along(tracer: RayQueries, origins: np.ndarray, dirs: np.ndarray, *, screen: ScreenCache | None = None) -> np.ndarray:
    """`tracer.radiance` (trace, shade like a primary hit, sky where it misses, media on the
    segment), with the shading of hits the camera sees directly taken from the frame (`screen`).
    origins, dirs (N, 3) -> (N, 3)."""
    if screen is None:
        return tracer.radiance(origins, dirs)[0]
    h = tracer.intersect(origins, dirs)
    lit = np.empty((len(dirs), 3), np.float32)
    ok = _screen_reuse(screen, tracer, origins, dirs, h, out=lit)
    lit, seen = shade_seen(tracer, origins, dirs, h, known=ok, out=lit)
    return tracer.attenuate(lit, origins, dirs, seen) if tracer.media else lit


def reflected_radiance(tracer: RayQueries, surface: WaterSurface, points: np.ndarray, normals: np.ndarray,
                       mirror: np.ndarray, *, interleave: Interleave | None = None,
                       screen: ScreenCache | None = None, own_side: np.ndarray | None = None) -> np.ndarray:
    """The SG lobe around the mirror directions (M, 3), integrated with its sigma points (ClimateNeRF
    supp. Eqs. 13-14): each traced and shaded like a primary hit, sky where it misses, media on
    its segment (`radiance_along`). points, normals (M, 3). Interleaved: own_side (M, P, 3) may
    give each ray's own side points (from `surface_optics`). -> (M, 3)."""
    m = len(points)
    up = surface.level_plane.normal
    rule = _lobe_rule(surface, interleave)
    # All of a point's lobe rays leave on the air side (they are folded above the plane), so
    # they share the origin spawned for the mirror direction.
    origin = spawn_ray(points, normals, mirror)
    p = rule.per_parity
    if p == 0:  # a perfectly sharp lobe is one mirror ray
        return radiance_along(tracer, origin, mirror, screen=screen)
    if interleave is None:
        dirs = optics.lobe_rule_dirs(mirror, rule, up)
        k = dirs.shape[1]
        rgb = radiance_along(tracer, np.repeat(origin, k, axis=0), dirs.reshape(-1, 3), screen=screen)
        return np.einsum("mkc,k->mc", rgb.reshape(m, k, 3), rule.weights.astype(np.float32)).astype(np.float32)
    # Interleaved: the centre and this ray's own side points, then the block-mates' side points.
    par = np.asarray(interleave.parity, np.int64)
    own_dir = _side_dirs(mirror, par, rule, up) if own_side is None else own_side  # (M, P, 3)
    own_rows = np.ascontiguousarray(own_dir.transpose(1, 0, 2)).reshape(-1, 3)  # row j M + i: point j of ray i
    rgb = radiance_along(tracer, np.concatenate([origin] * (1 + p)), np.concatenate([mirror, own_rows]), screen=screen)
    centre, own = rgb[:m], rgb[m:]
    src = _interleave_sources(interleave)  # (M, G): which ray traced each side group of this ray's block
    mi, si = _interleave_fill_missing(interleave, src)  # groups no block-mate traced: one of them traces each
    missing = np.zeros((0, 3), np.float32)
    if len(mi):
        md = _side_dirs(mirror[mi], si, rule, up).reshape(-1, 3)  # row j' P + j: point j of missing group j'
        missing = radiance_along(tracer, np.repeat(origin[mi], p, axis=0), md, screen=screen)
    return _interleave_combine(centre, own, src, missing, rule)


def _lobe_rule(surface: WaterSurface, interleave: Interleave | None) -> optics.LobeRule:
    """The surface's lobe rule, its side points dealt into the interleave's groups (B^2 for
    B x B blocks); without an interleave, as built."""
    rule = surface.optics.rule
    return rule if interleave is None else rule.grouped(interleave.groups)


def _side_dirs(mirror: np.ndarray, parity: np.ndarray, rule: optics.LobeRule, up: np.ndarray) -> np.ndarray:
    """The P side points of group `parity` (M,) in 0..G - 1 of `rule` (`optics.lobe_side_dirs`) of
    the lobes centred on mirror (M, 3). -> (M, P, 3) float32."""
    return optics.lobe_side_dirs(mirror, parity, rule, up)


def _interleave_sources(interleave: Interleave) -> np.ndarray:
    """(M, G) int32 (`SOURCE_DTYPE`): which ray of `interleave` traces side group 0..G - 1 for each
    ray (-1: none nearby): in the window around it (an image's rays, `interleave.pixel`) or of its block. The
    kernels; `_reference.interleave_window_sources` and `_reference.interleave_sources` their
    references."""
    from ._water_kernels import interleave_sources, interleave_window_sources

    _check_source_ids(len(interleave.block), interleave.groups)
    src = np.empty((len(interleave.block), interleave.groups), SOURCE_DTYPE)
    if interleave.pixel is not None:
        interleave_window_sources(np.ascontiguousarray(interleave.pixel, np.int64), int(interleave.height),
                                  int(interleave.width), int(interleave.block_size), src)
        return src
    interleave_sources(np.ascontiguousarray(interleave.block, np.int64), np.ascontiguousarray(interleave.parity, np.int64), src)
    return src


def _check_source_ids(m: int, groups: int) -> None:
    """The (m, groups) source table holds ray ids 0..m - 1 and the missing (block, group) pairs'
    -1 - j in `SOURCE_DTYPE`, j < J <= m groups (a block of few members lacks up to groups - 1
    groups, so J is not below m): past its range the kernels' stores would wrap silently, so
    m groups is refused past it (before the table is allocated: it is then 2^31 entries)."""
    if m * groups > np.iinfo(SOURCE_DTYPE).max:
        raise ValueError(f"interleaved sigma points: {m} rays x {groups} side groups exceed the "
                         f"{np.dtype(SOURCE_DTYPE).name} source table ({np.iinfo(SOURCE_DTYPE).max}); "
                         "render the frame in tiles")


def _interleave_fill_missing(interleave: Interleave, src: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The side groups rays of a block found no source for (src < 0 in the (M, G) table of
    `_interleave_sources`, edited in place): each traced once for its block, by the block's rays
    in turn -> (rows, groups) (J,) int64: the ray that traces the j-th and its group; each
    member lacking it gets src = -1 - j. The kernel; `_reference.interleave_fill_missing` is its
    reference."""
    from ._water_kernels import interleave_fill_missing

    if not src.flags.c_contiguous or src.dtype != SOURCE_DTYPE:
        raise ValueError(f"_interleave_fill_missing: src must be a C-contiguous {np.dtype(SOURCE_DTYPE).name} table "
                         "(it is edited in place)")
    if src.shape[1] > 64:  # the kernel keeps a ray's lacking groups in one 64-bit mask
        raise ValueError(f"_interleave_fill_missing: at most 64 groups (8 x 8 blocks), got {src.shape[1]}")
    _check_source_ids(*src.shape)  # the -1 - j it stores
    return interleave_fill_missing(np.ascontiguousarray(interleave.block, np.int64), src)


def _interleave_combine(centre: np.ndarray, own: np.ndarray, src: np.ndarray, missing: np.ndarray,
                        rule: optics.LobeRule) -> np.ndarray:
    """The lobe sum w0 L_centre + w1 sum_q sum_j L_side(q, j) (Eq. 14, `optics.LobeRule`) of
    interleaved rays: centre (M, 3) float32 radiance of each ray's centre, own (P M, 3) of its own
    side points (row j M + i: point j of ray i); src (M, G): the ray whose own side group is
    group q (>= 0), or -1 - j' for group j' of missing (P J, 3) (row j' P + j). The fused
    kernel; `_reference.interleave_combine` is its reference. -> (M, 3)."""
    from ._water_kernels import interleave_combine

    out = np.empty((len(centre), 3), np.float32)
    f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
    interleave_combine(f32(centre), f32(own), np.ascontiguousarray(src, SOURCE_DTYPE), f32(missing).reshape(-1, 3),
                       int(rule.per_parity), float(rule.w0), float(rule.w1), out)
    return out


def refracted_radiance(tracer: RayQueries, surface: WaterSurface, points: np.ndarray, dirs: np.ndarray, normals: np.ndarray,
                       *, screen: ScreenCache | None = None, refracted: np.ndarray | None = None) -> np.ndarray:
    """What the refracted rays see under the water: the scene at the refracted hit blended with
    the water colour over the underwater length D (Eq. 16). From the air there is no TIR.
    screen: reuse the frame's shading of points the camera sees directly; refracted: the
    refracted directions (M, 3) if already known. -> (M, 3)."""
    td = optics.refract(dirs, normals, surface.optics.ior)[0] if refracted is None else refracted
    o = spawn_ray(points, normals, td)
    h = tracer.intersect(o, td)
    if screen is None:
        lit, seen = shade_seen(tracer, o, td, h)
    else:
        lit = np.empty((len(td), 3), np.float32)
        reused = _screen_reuse(screen, tracer, o, td, h, out=lit)
        lit, seen = shade_seen(tracer, o, td, h, known=reused, out=lit)
    # under water the air's media do not apply: the water's own attenuation (Eq. 16) does, over
    # the path to what the ray shows (a field run's shell past a hole of its mesh: at the shell's
    # depth, not an endless path that leaves only the water's colour)
    return attenuate_in_water(lit, seen, surface.optics)


def _screen_reuse(screen: ScreenCache, tracer: RayQueries, origins: np.ndarray, dirs: np.ndarray, h: Hits, *,
                  out: np.ndarray) -> np.ndarray:
    """`_screen_lookup`'s ok (its radiance written into out), less the rays the tracer colours
    from a view of its own first (`own_rays`: a splat's render from the mirrored camera, which is
    the reflection's colour where the screen's is the camera's view-dependent one)."""
    ok, _ = _screen_lookup(screen, h, out=out)
    own = getattr(tracer, "own_rays", None)
    if own is not None and ok.any():
        ok &= ~own(origins, dirs, h)
    return ok


def _screen_lookup(screen: ScreenCache, h: Hits, *, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which hits the camera sees directly (its nearest pixel's primary hit is the same point,
    within REUSE_FOOTPRINTS of that pixel's footprint, on a surface facing the same way)
    -> (ok (M,) bool, pixel (M,) int). out (M, 3) float32: also write each ok hit's pixel
    radiance (screen.rgb) there. The fused kernel; `_reference.screen_lookup` is its reference."""
    from ._water_kernels import HitQuery, LookupOut, Pinhole, ReuseTest, ScreenBuffers, screen_lookup

    cam = screen.camera
    m = len(h)
    ok = np.empty(m, np.bool_)
    pix = np.empty(m, np.int64)
    f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
    none = np.zeros((0, 3), np.float32)
    screen_lookup(HitQuery(f32(h.point), f32(h.normal), np.ascontiguousarray(h.hit)),
                  Pinhole(f32(cam.c2w[:3, :3]), f32(cam.origin), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy),
                          int(cam.width), int(cam.height)),
                  ScreenBuffers(f32(screen.points), f32(screen.normals), np.ascontiguousarray(screen.hit),
                                none if out is None else f32(screen.rgb)),
                  ReuseTest(float(REUSE_FOOTPRINTS), float(MAX_FOOTPRINT_STRETCH), float(REUSE_MIN_NORMAL_COS)),
                  LookupOut(ok, pix, none if out is None else out))
    return ok, pix


def surface_optics(surface: WaterSurface, dirs: np.ndarray, normals: np.ndarray, parity: np.ndarray,
                   rule: optics.LobeRule | None = None):
    """`_reference.surface_optics` as fused numba kernels (float32; the same formulas): R, mirror and
    refraction by `surface_from_above`, the side points of group `parity` of `rule` (None: the
    surface's, as built) by `rays_from_above`'s `_lobe_point`."""
    from ._water_kernels import lobe_side_points, surface_from_above

    opt = surface.optics
    rule = opt.rule if rule is None else rule
    m = len(dirs)
    R = np.empty(m, np.float32)
    mirror, centre, td = (np.empty((m, 3), np.float32) for _ in range(3))
    f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
    up = f32(surface.level_plane.normal)
    parity = np.ascontiguousarray(parity, np.int64)
    surface_from_above(f32(dirs), f32(normals), up, np.float32(opt.ior),
                       np.float32(-1.0 if opt.reflectance is None else opt.reflectance), 0.0,
                       parity, R, mirror, centre, td)
    side = np.empty((m, rule.per_parity, 3), np.float32)
    lobe_side_points(mirror, up, f32(rule.side), parity, side)
    return R, mirror, side, td


def shade_from_above(tracer: RayQueries, surface: WaterSurface, points: np.ndarray, dirs: np.ndarray, normals: np.ndarray,
                     *, interleave: Interleave | None = None, screen: ScreenCache | None = None,
                     fused: bool = True, mirror_face: np.ndarray | None = None) -> np.ndarray:
    """Radiance toward the viewer at surface points seen from the air: R L_reflected +
    (1 - R) L_refracted. points, dirs, normals (M, 3); normals toward the air. -> (M, 3).
    fused: the mirror lobe or interleaved lobe points go through `_shade_from_above_fused`
    (one Embree batch, fused kernels); False, or every lobe point at every pixel: the plain path
    here, which is its reference. mirror_face (M,) int64: where the fused path runs, the face
    each mirror ray hit (-1 sky) is written there (`CoarseSecondary`'s guard); else untouched."""
    if fused and (interleave is not None or surface.optics.rule.per_parity == 0):
        return _shade_from_above_fused(tracer, surface, points, dirs, normals, interleave=interleave, screen=screen,
                                       mirror_face=mirror_face)
    parity = np.zeros(len(dirs), np.int64) if interleave is None else interleave.parity
    R, mirror, side, td = surface_optics(surface, dirs, normals, parity, _lobe_rule(surface, interleave))
    out = R[:, None] * reflected_radiance(tracer, surface, points, normals, mirror, interleave=interleave,
                                          screen=screen, own_side=side)
    need = np.flatnonzero(R < 1.0)  # forced R = 1 (a mirror) casts no refraction rays
    if len(need) == len(R):
        out += (1.0 - R)[:, None] * refracted_radiance(tracer, surface, points, dirs, normals, screen=screen, refracted=td)
    elif len(need):
        under = refracted_radiance(tracer, surface, points[need], dirs[need], normals[need], screen=screen, refracted=td[need])
        out[need] += (1.0 - R[need])[:, None] * under
    return out.astype(np.float32, copy=False)


def _shade_from_above_fused(tracer: RayQueries, surface: WaterSurface, points: np.ndarray, dirs: np.ndarray, normals: np.ndarray,
                            *, interleave: Interleave | None, screen: ScreenCache | None,
                            mirror_face: np.ndarray | None = None) -> np.ndarray:
    """`shade_from_above` with the mirror ray (a sharp lobe) or interleaved lobe points: the
    mirror, own side points and refracted rays of every point written by one kernel
    (`rays_from_above`, origins spawned there), traced, screen-looked-up and shaded as one
    batch (one shadow-ray batch), fog on the reflected segments, and the sigma-point sum,
    Fresnel mix and underwater attenuation in one kernel (`combine_from_above`)."""
    from ._water_kernels import combine_from_above, rays_from_above

    opt = surface.optics
    up = np.asarray(surface.level_plane.normal, np.float32)
    rule = _lobe_rule(surface, interleave)
    m = len(dirs)
    n_side = rule.per_parity  # a sharp lobe is one mirror ray; else interleaved: its own side points
    with_refr = opt.reflectance is None or opt.reflectance < 1.0  # forced R = 1 casts no refraction rays
    rows = (1 + n_side + int(with_refr)) * m
    f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
    R = np.empty(m, np.float32)
    o = np.empty((rows, 3), np.float32)
    d = np.empty((rows, 3), np.float32)
    parity = np.zeros(m, np.int64) if interleave is None else np.ascontiguousarray(interleave.parity, np.int64)
    rays_from_above(f32(points), f32(dirs), f32(normals), up, np.float32(opt.ior),
                    np.float32(-1.0 if opt.reflectance is None else opt.reflectance),
                    np.ascontiguousarray(rule.side, np.float32).reshape(rule.groups, n_side, 3), parity, n_side, bool(with_refr), np.float32(RAY_OFFSET_FACTOR), R, o, d)
    h = tracer.intersect(o, d)
    if mirror_face is not None:
        mirror_face[:] = h.face[:m]
    if screen is None:
        lit, seen = shade_seen(tracer, o, d, h)
    else:
        lit = np.empty((rows, 3), np.float32)
        reused = _screen_reuse(screen, tracer, o, d, h, out=lit)
        lit, seen = shade_seen(tracer, o, d, h, known=reused, out=lit)
    kr = (1 + n_side) * m  # the reflected rays: fog on their segments (under water: Eq. 16 instead)
    if tracer.media:
        lit[:kr] = tracer.attenuate(lit[:kr], o[:kr], d[:kr], seen[:kr])
    src = np.zeros((0, rule.groups), SOURCE_DTYPE)
    missing = np.zeros((0, 3), np.float32)
    if n_side:
        src = _interleave_sources(interleave)  # (M, G): which ray traced each side group of this ray's block
        mi, si = _interleave_fill_missing(interleave, src)  # groups no block-mate traced: one of them traces each
        if len(mi):
            md = _side_dirs(d[mi], si, rule, up).reshape(-1, 3)  # row j' P + j: point j of missing group j'
            missing = radiance_along(tracer, np.repeat(o[mi], n_side, axis=0), md, screen=screen)
    out = np.empty((m, 3), np.float32)
    refr_t = seen[kr:] if with_refr else np.zeros(0, np.float32)  # the fox's refracted rays missed the
    # mesh under its lake 96 % of the time (view 0, 135x240): with an endless path the lake was the
    # water's flat colour, and only the few that struck the submerged wall (99 % of its white
    # blotches, 0.14 m of water, median) showed the wall
    combine_from_above(R, lit, np.ascontiguousarray(refr_t), n_side, bool(with_refr), src, f32(missing),
                       float(rule.w0), float(rule.w1), float(opt.beta_c_per_m), f32(opt.color), out)
    return out


def shade_from_below(tracer: RayQueries, surface: WaterSurface, points: np.ndarray, dirs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Radiance toward a submerged viewer at surface points seen from below: the mirror of the
    underwater scene (attenuated over its path) and, inside Snell's window, the air beyond
    (total internal reflection outside it: R = 1). One ray each way. -> (M, 3)."""
    opt = surface.optics
    n_up = surface.level_plane.normal
    cos_i = -np.einsum("ij,ij->i", dirs, normals)  # < 0: the ray arrives from the water side
    R = _reflectance(opt, np.minimum(cos_i, 0.0))
    r = optics.reflect(dirs, normals)
    # A mirror direction still going up (a steep facet) is folded back below the mean plane.
    dn = r @ n_up.astype(np.float32)
    r[dn > 0] -= 2.0 * dn[dn > 0, None] * n_up.astype(np.float32)
    o = spawn_ray(points, normals, r)
    h = tracer.intersect(o, r)
    lit, seen = shade_seen(tracer, o, r, h)  # a mirror ray past the mesh: the shell at its depth
    out = R[:, None] * attenuate_in_water(lit, seen, opt)
    td, tir = optics.refract(dirs, normals, 1.0 / opt.ior)
    go = np.flatnonzero(~tir & (R < 1.0))
    if len(go):
        rgb, _ = tracer.radiance(spawn_ray(points[go], normals[go], td[go]), td[go])
        out[go] += (1.0 - R[go])[:, None] * rgb
    return out.astype(np.float32)


@dataclass(frozen=True)
class CoarseSecondary:
    """The water's secondary rays (reflection, refraction, their shadows) traced on a coarser
    pixel grid and filled in between (`shade_from_above_coarse`): the pixels on every `scale`-th
    row and column of the height x width frame are shaded as a frame of their own (their lobe
    points shared over `block` x `block` windows of that grid, None: no sharing); a pixel between
    them takes the bilinear mix of the (up to 4) grid pixels around it where all of them are
    water seen from the air, their radiance is finite and agrees within `tolerance`
    (display-encoded, the largest channel's range, ~`tolerance` x 255 sRGB codes), its own wave
    normal is within `normal_cos` of theirs and its own mirror ray (one intersect, no shading)
    hits the face theirs hit; every other pixel (the water's edge, a reflected skyline, a pole
    or window frame reflected between grid pixels, ripples) traces its own rays as before.
    Limit: what varies inside one reflected face between grid pixels (texture, a shadow edge
    on it, the refracted ground) is smoothed: on the street at 160 x 90 (camera 2, aa 0) no
    water pixel is more than 10 sRGB codes off full rate, 5 of 7712 more than 4 (the face guard
    took the worst from 74 codes). scale 1 is not built (the full-rate path is today's, bit for
    bit)."""

    height: int
    width: int
    scale: int = 2
    tolerance: float = 2.0 / 255.0
    normal_cos: float = 0.9995
    block: int | None = None
    window: bool = True


def coarse_fill(pix: np.ndarray, coarse: np.ndarray, lit_c: np.ndarray, normals: np.ndarray,
                grid: CoarseSecondary, faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which of M water rays at pixels pix (M,) (row-major ids of grid's frame) that are not on
    the coarse grid (coarse (M,) bool) may take the bilinear mix of their grid neighbours'
    radiance lit_c (C, 3) (the coarse rays', in their order), and that mix: every neighbour it
    mixes is water, its radiance finite and <= 1 (above, the display encoding clips and the
    tolerance cannot see a difference), their display radiance within the tolerance, their
    wave normals (normals (M, 3)) near its own and, given faces (M,) (the face each ray's
    mirror ray hit, -1 sky), their face its own. -> (filled (M,) bool, rgb (M, 3) float32: the
    mix where filled, else 0). The fused kernel (`_water_kernels.coarse_fill`);
    `_reference.coarse_fill` is its definition."""
    from ._water_kernels import coarse_fill as kernel

    m = len(pix)
    rgb = np.zeros((m, 3), np.float32)
    filled = np.zeros(m, bool)
    fine = np.flatnonzero(~coarse)
    if not len(fine) or not coarse.any():
        return filled, rgb
    ci = np.flatnonzero(coarse)
    row_of = np.full(int(grid.height) * int(grid.width), -1, np.int64)
    row_of[pix[ci]] = np.arange(len(ci))
    lit_c = np.ascontiguousarray(lit_c, np.float32)
    disp = linear_to_srgb(lit_c)
    kernel(np.ascontiguousarray(pix, np.int64), fine, row_of, lit_c, disp, ci,
           np.ascontiguousarray(normals, np.float32),
           np.zeros(0, np.int64) if faces is None else np.ascontiguousarray(faces, np.int64), int(grid.height), int(grid.width), int(grid.scale),
           np.float32(grid.tolerance), np.float32(grid.normal_cos), filled, rgb)
    return filled, rgb


def _mirror_faces(tracer: RayQueries, surface: WaterSurface, points: np.ndarray, dirs: np.ndarray,
                  normals: np.ndarray) -> np.ndarray:
    """The face (M,) int64 (-1: sky) each surface point's mirror ray hits, the ray exactly as
    `_shade_from_above_fused` casts it (`rays_from_above` without lobe or refraction rows): one
    intersect each, no shading, the fill's guard against a reflected feature between grid
    pixels (a pole, a window frame) that their radiance alone cannot see."""
    from ._water_kernels import rays_from_above

    opt = surface.optics
    m = len(dirs)
    f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
    R = np.empty(m, np.float32)
    o = np.empty((m, 3), np.float32)
    d = np.empty((m, 3), np.float32)
    rays_from_above(f32(points), f32(dirs), f32(normals), np.asarray(surface.level_plane.normal, np.float32),
                    np.float32(opt.ior), np.float32(-1.0 if opt.reflectance is None else opt.reflectance),
                    np.zeros((1, 0, 3), np.float32), np.zeros(m, np.int64), 0, False, np.float32(RAY_OFFSET_FACTOR), R, o, d)
    return np.asarray(tracer.intersect(o, d).face, np.int64)


def shade_from_above_coarse(tracer: RayQueries, surface: WaterSurface, points: np.ndarray, dirs: np.ndarray,
                            normals: np.ndarray, pix: np.ndarray, grid: CoarseSecondary, *,
                            interleave: Interleave | None = None, screen: ScreenCache | None = None) -> np.ndarray:
    """`shade_from_above` of M rays at frame pixels pix (M,), its secondary rays on `grid`'s
    coarse grid and filled in between (`CoarseSecondary`, `coarse_fill`); interleave: the
    full-rate interleave of these rays, for the pixels that trace their own. -> (M, 3)."""
    s = int(grid.scale)
    hc, wc = -(-grid.height // s), -(-grid.width // s)
    r, c = np.divmod(np.asarray(pix, np.int64), int(grid.width))
    coarse = (r % s == 0) & (c % s == 0)
    ci = np.flatnonzero(coarse)
    il_c = None
    if grid.block is not None and len(ci):
        cid = (r[ci] // s) * wc + c[ci] // s  # the grid rays' pixels in the grid's own image
        il_c = Interleave.image(hc, wc, int(grid.block), window=grid.window).take(cid)
    out = np.empty((len(pix), 3), np.float32)
    face_c = np.full(len(ci), -3, np.int64)  # -3: the grid's shading pass did not say (its plain path)
    lit_c = shade_from_above(tracer, surface, points[ci], dirs[ci], normals[ci], interleave=il_c, screen=screen,
                             mirror_face=face_c)
    out[ci] = lit_c
    filled, rgb = coarse_fill(pix, coarse, lit_c, normals, grid)
    if filled.any():  # the mirror-face guard, its rays only for the pixels it may still fill (and the grid's if unknown)
        faces = np.full(len(pix), -2, np.int64)  # -2: not traced, and never asked (no fill without it)
        faces[ci] = face_c
        need = np.flatnonzero(filled) if len(ci) and face_c.min() >= -1 else np.flatnonzero(coarse | filled)
        faces[need] = _mirror_faces(tracer, surface, points[need], dirs[need], normals[need])
        filled, rgb = coarse_fill(pix, coarse, lit_c, normals, grid, faces)
    out[filled] = rgb[filled]
    own = np.flatnonzero(~coarse & ~filled)
    if len(own):
        il = None if interleave is None else interleave.take(own)
        out[own] = shade_from_above(tracer, surface, points[own], dirs[own], normals[own], interleave=il, screen=screen)
    return out
