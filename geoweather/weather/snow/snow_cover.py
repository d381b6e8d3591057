"""Preparing the snow cover of a scene: where snow lands, its metaballs, its mesh, its shading.

The steps (ClimateNeRF supp. §1.2-1.3, with Embree instead of trained networks):
1. the region: blocks of the scene inside the union of the camera path's frusta, out to the
   distance where the snow's depth falls under a pixel (`CoverRegion`);
2. metaballs by nested voxel sampling of the upward surfaces in the region, each sample
   weighted by sigmoid(a' (n.up - cos theta0)) x V_g, V_g the fraction of k occlusion rays,
   jittered in a cone around the direction snow comes from, that reach the sky;
3. the cover's surface sigma_snow = tau_snow by sparse marching cubes around the balls, each
   block at the resolution its smallest ball and its distance to the path ask for;
4. per vertex: density-gradient normals, the greyscale of the surface underneath, sun
   visibility (Embree shadow rays) and the radiance of Eq. 19 / 22, baked once.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from ...config import check_fits
from ...geometry.frusta import finest_pixel_angle, spheres_in_frusta
from ...geometry.sampling import RADIUS_PER_CELL, W_MIN, Metaballs, SurfaceSamples, cone_frame, nest_radii, nested_voxel_sampling
from ...geometry.sparse_mc import sparse_marching_cubes
from ...physics.metaball_grid import MetaballGrid
from ...physics.metaballs import amplitude_for_weight, flat_layer_field, gradient_normals, slope_weight, tau_for_depth
from ...physics.snow_shading import greyscale, snow_radiance
from ...conventions import RAY_OFFSET_FACTOR
from ...rays import Hits, spawn_ray

if TYPE_CHECKING:  # pragma: no cover
    from ...cameras import Camera
    from ...contracts import Intersector, SceneView
    from .snow import Snow

BLOCK_PER_RADIUS = 4.0
"""Region and marching-cubes blocks are 4 R_0 on a side (2 m for 0.5 m balls)."""
REGION_BYTES_PER_BLOCK = 64
"""Memory per block of the cover region while it is built (index, centre, masks)."""
BYTES_PER_BALL = 256
"""Memory per metaball candidate through sampling, visibility and the ball grid, rounded up."""
FAR_PIXELS = 1.0
"""The cover is built out to where its depth spans this many pixels; beyond, snow is painted."""
CELL_PIXELS = 4.0
"""A marching-cubes cell may span this many pixels at its block's distance from the path (the
shading normals come from the density gradient, so facets do not show, only silhouettes)..."""
CELL_MIN_PER_RADIUS = 0.5
"""...but never less than R_min / 2 of the block's smallest ball (finer adds nothing) nor more
than R_0 / 2 (coarser loses the layer's shape)."""
CELL_PER_THICKNESS = 1.8
"""...and at most 1.8 x a layer's depth: the slab around a surface (depth above, depth below)
is then always sampled, so a thin layer (a small nest's) is never missed between vertices."""
MIN_CELLS, MAX_CELLS = 4, 64
KEEP_BELOW = 0.5
"""Lattice vertices deeper than half the thinnest layer's depth under the surface the snow lies
on are masked: the lower sheet of the metaball slab is inside the ground, never seen."""
RAY_CHUNK = 1 << 20


@dataclass
class CoverRegion:
    """Blocks (side block_m, lattice from origin) that the cover is built in: dense bool grid
    `inside` of shape dims. `contains(points, dilated=)`: the undilated region decides where
    snow is painted instead; the cover is built one block further (`dilated`) so the two overlap."""

    origin: np.ndarray
    block_m: float
    inside: np.ndarray
    dilated: np.ndarray

    @classmethod
    def build(cls, bounds: np.ndarray, block_m: float, cameras: Sequence["Camera"], far_m: float) -> "CoverRegion":
        lo = np.asarray(bounds[0], np.float64) - block_m
        hi = np.asarray(bounds[1], np.float64) + block_m
        nf = np.maximum(np.ceil((hi - lo) / block_m), 1)
        check_fits("snow.metaball_size_m", float(np.prod(nf)) * REGION_BYTES_PER_BLOCK,
                   f"the cover region ({nf[0]:.3g} x {nf[1]:.3g} x {nf[2]:.3g} blocks of {block_m:g} m)",
                   hint="raise metaball_size_m")
        dims = nf.astype(np.int64)
        ijk = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3)
        centres = lo + (ijk + 0.5) * block_m
        if cameras:
            inside = spheres_in_frusta(centres, block_m * np.sqrt(3) / 2, cameras, far_m=far_m).reshape(tuple(dims))
        else:
            inside = np.ones(tuple(dims), bool)  # no camera path: the whole scene
        from scipy.ndimage import binary_dilation

        dil = binary_dilation(inside, structure=np.ones((3, 3, 3), bool))  # one block, 26-neighbours
        return cls(lo, float(block_m), inside, dil)

    def block_of(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N, 3) int64 block indices (may lie outside the grid)."""
        return np.floor((np.asarray(points, np.float64) - self.origin) / self.block_m).astype(np.int64)

    def contains(self, points: np.ndarray, *, dilated: bool = False) -> np.ndarray:
        grid = self.dilated if dilated else self.inside
        b = self.block_of(points)
        ok = ((b >= 0) & (b < np.asarray(grid.shape))).all(axis=1)
        out = np.zeros(len(b), bool)
        out[ok] = grid[b[ok, 0], b[ok, 1], b[ok, 2]]
        return out


@dataclass(frozen=True)
class SnowCover:
    """The prepared cover. balls, grid (for queries), tau; the mesh (vertices (V, 3) f32, faces
    (F, 3) i64) with per-vertex normals (V, 3), greyscale under the snow c (V,), sun visibility
    (V,) and baked radiance (V, 3); the region; far_m; stats for the manifest."""

    balls: Metaballs
    grid: MetaballGrid
    tau: float
    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    vertex_grey: np.ndarray
    vertex_sun: np.ndarray
    vertex_radiance: np.ndarray
    region: CoverRegion | None
    far_m: float
    stats: dict[str, Any] = field(default_factory=dict)
    depth_by_weight: str = "amplitude"
    """The resolved `Snow.depth_by_weight` ("auto" decided for this scene: `depth_mode`)."""
    fill_m: float = 0.0
    """Under "column" depths, the metres of snow that fill the surface's bumps
    (`Snow.column_fill_roughness` x its roughness; `column_top`); 0 under the others."""


def fall_direction(cfg: "Snow", up: np.ndarray) -> np.ndarray:
    """Unit direction snow travels (downward): cfg.fall_dir, or -fall_speed up + horizontal wind."""
    up = np.asarray(up, np.float64)
    if cfg.fall_dir is not None:
        d = np.asarray(cfg.fall_dir, np.float64)
    else:
        w = np.array([cfg.wind_mps[0], cfg.wind_mps[1], 0.0])
        w -= (w @ up) * up  # wind blows in the plane perpendicular to up
        d = w - cfg.fall_speed_mps * up
    return d / np.linalg.norm(d)


def fall_visibility(caster: "Intersector", points: np.ndarray, normals: np.ndarray, sky_dir: np.ndarray, *, k: int, cone_rad: float,
                    rng: np.random.Generator | None, progress=None, clearance_m: float = 0.0, field: "FieldFall | None" = None,
                    phase: np.ndarray | None = None) -> np.ndarray:
    """V_g: fraction of k occlusion rays toward the sky (cone of half-angle cone_rad around
    sky_dir = -fall direction, stratified, randomly rotated per point) that escape the scene;
    phase (N,): each point's rotation in radians (`cell_phase`), instead of draws from rng;
    each ray starts `clearance_m` along its direction past its spawn point (`Snow.fall_clearance_m`:
    what lies closer is ignored; 0: the exact test). field: the rays ask the trained field
    instead of the caster (`FieldFall.blocked`; clearance_m is then not used: the field's test
    has its own start, `Snow.field_start_voxels`).

    points, normals: (N, 3) (face normals); -> (N,) float32 in [0, 1].
    """
    n = len(points)
    vis = np.zeros(n, np.float32)
    phase = rng.uniform(0.0, 2 * np.pi, n) if phase is None else np.asarray(phase, np.float64)
    step = max(1, RAY_CHUNK // k)
    for s in range(0, n, step):
        e = min(n, s + step)
        o, d = cone_rays(points[s:e], normals[s:e], sky_dir, cone_rad, k, phase[s:e])
        if field is not None:
            occ = field.blocked(o, d)
        else:
            if clearance_m > 0:
                o += d * np.float32(clearance_m)
            occ = caster.occluded(o, d)
        vis[s:e] = 1.0 - occ.reshape(-1, k).mean(axis=1)
        if progress is not None:
            progress.update(e - s)
    return vis


def cell_phase(points: np.ndarray, cell_m: float) -> np.ndarray:
    """(N,) float64 cone rotation in [0, 2 pi) of each point (N, 3): an R3 low-discrepancy hash
    of the cell of side `cell_m` it lies in (frac(i a1 + j a2 + k a3), a the powers of 1 / the
    plastic number's 3-d analogue), so a point's fall rays depend on where it is, not on where
    it sits in a batch (`fall_visibility`'s phase where the rays are cast per frame: the same
    point gets the same V_g in every frame and every pass), and neighbouring cells get
    well-spread rotations, so V_g across a shelter's edge is dithered cell by cell rather than
    stepped along a whole face."""
    g = 1.2207440846057596
    ijk = np.floor(np.asarray(points, np.float64) / float(cell_m))
    return 2 * np.pi * np.modf(ijk @ np.array([1 / g, 1 / g ** 2, 1 / g ** 3]))[0] % (2 * np.pi)


def cone_rays(points: np.ndarray, normals: np.ndarray, axis: np.ndarray, half_angle_rad: float, k: int,
              phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The k `geometry.sampling.cone_directions` of each point's phase as rays leaving the points
    (origins as `rays.spawn_ray` offsets them), in one parallel pass: no (N k, 3) temporaries
    but the outputs (the numpy steps took ~10 % of the street's snow prepare). points, normals
    (N, 3) float32; phase (N,). -> (origins, dirs) (N k, 3) float32, point i's rays at rows
    i k .. i k + k - 1. `_reference.cone_rays` is its reference."""
    from ._snow_kernels import cone_rays_kernel

    axis = np.asarray(axis, np.float64)
    axis = axis / np.linalg.norm(axis)
    n = len(phase)
    o = np.empty((n * k, 3), np.float32)
    d = np.empty((n * k, 3), np.float32)
    if n == 0:
        return o, d
    on_axis = k == 1 or half_angle_rad == 0
    e1, e2, cos_t, sin_t = (np.zeros(3), np.zeros(3), np.ones(k), np.zeros(k)) if on_axis else cone_frame(axis, half_angle_rad, k)
    cone_rays_kernel(np.ascontiguousarray(points, np.float32), np.ascontiguousarray(normals, np.float32), axis, e1, e2,
                     cos_t, sin_t, np.ascontiguousarray(phase, np.float64), float(np.pi * (3.0 - np.sqrt(5.0))),
                     np.float32(RAY_OFFSET_FACTOR), bool(on_axis), o, d)
    return o, d


def sun_visibility(caster: "Intersector", points: np.ndarray, normals: np.ndarray, sun_dir: np.ndarray) -> np.ndarray:
    """V_s: 1 where a ray toward the sun escapes, else 0. -> (N,) float32."""
    out = np.zeros(len(points), np.float32)
    for s in range(0, len(points), RAY_CHUNK):
        p, nn = points[s:s + RAY_CHUNK], normals[s:s + RAY_CHUNK]
        d = np.broadcast_to(np.asarray(sun_dir, np.float32), p.shape)
        out[s:s + RAY_CHUNK] = ~caster.occluded(spawn_ray(p, nn, d), d)
    return out


def sky_tint(sky, normals: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Hemispherical sky light on normals, scaled so an upward normal's has unit mean: the
    colour of the V_s0 (shadow) part of Eq. 19. -> (N, 3) float32."""
    amb = sky.ambient(normals, up)
    ref = float(np.mean(sky.ambient(np.asarray(up, np.float32)[None], up)))
    return (amb / max(ref, 1e-6)).astype(np.float32)


def ball_greyscale(scene: "SceneView", balls: Metaballs, albedo_fn=None) -> np.ndarray:
    """Greyscale c of Eq. 19 of the surface under each ball (the scene's albedo at its sample,
    through albedo_fn(hits, albedo) when given, e.g. the winter restyle). -> (M,) float32."""
    if len(balls) == 0:
        return np.zeros(0, np.float32)
    hits = Hits(np.zeros(len(balls), np.float32), balls.face, balls.bary, balls.normals, balls.centres)
    alb = np.asarray(scene.appearance.albedo(hits), np.float32)
    if albedo_fn is not None:
        alb = albedo_fn(hits, alb)
    return greyscale(alb)


def shade_points(grid: MetaballGrid, caster: "Intersector", points: np.ndarray, cfg: "Snow", scene: "SceneView") -> tuple[np.ndarray, ...]:
    """Eq. 19 / 22 at arbitrary points on the cover, straight from the field and Embree: the
    reference the baked per-vertex shading is measured against. Where `underside_by_support`
    holds, points below the surface their balls lie on (the balls' kernel-weighted height
    `side` < 0) are shaded by the nearest ball's normal (the surface's), not the cover's own.

    -> (radiance (N, 3), normals (N, 3) the cover's own, greyscale c (N,), sun visibility (N,)).
    """
    _, g, side, c = grid.evaluate(points)
    scale = float(np.max(grid.sigmas / grid.radii)) if grid.n_balls else 1.0
    n = gradient_normals(g, scene.up, scale=scale)
    ns = n
    if underside_by_support(scene, cfg) and grid.n_balls:
        below = np.flatnonzero(side < 0)
        if len(below):
            from scipy.spatial import cKDTree

            _, nearest = cKDTree(grid.centres).query(np.asarray(points, np.float64)[below])
            ns = n.copy()
            ns[below] = grid.normals[nearest]
    sun = scene.sky.sun
    v = sun_visibility(caster, np.asarray(points, np.float32), ns, sun.dir)
    rad = snow_radiance(c.astype(np.float32), ns, v, color=cfg.color, c0=cfg.c0, beta_s=cfg.beta_s, v_s0=cfg.v_s0,
                        gamma=cfg.gamma, sun_dir=sun.dir, sun_rgb=sun.irradiance, sky_rgb=sky_tint(scene.sky, ns, scene.up))
    return rad, n, c.astype(np.float32), v


def underside_by_support(scene: "SceneView", cfg: "Snow") -> bool:
    """`Snow.underside_shading` resolved for the scene: "support" (True) on "auto" where the
    scene's appearance is a trained field (it answers `transmittance`: a reconstruct run, where
    it was measured), else the cover's own normals (meshes, and splat scenes: not measured)."""
    if cfg.underside_shading == "auto":
        return callable(getattr(scene.appearance, "transmittance", None))
    return cfg.underside_shading == "support"


def cover_far_m(cfg: "Snow", cameras: Sequence["Camera"]) -> float:
    """Distance from the path beyond which the cover's depth spans under FAR_PIXELS pixels."""
    if cfg.far_m is not None:
        return float(cfg.far_m)
    px = finest_pixel_angle(cameras)
    return float(cfg.depth_m / (px * FAR_PIXELS)) if np.isfinite(px) else np.inf


EXTRACTED_EXPOSURE_PASSES = 8
"""`Snow.exposure_smoothing` on a mesh extracted from a field: 8 rings (the splat proxy's
`normal_smoothing`), a few voxels of the extraction around each face."""


def fall_clearance(scene: "SceneView", cfg: "Snow") -> float:
    """Metres the fall-visibility rays start past the surface: `cfg.fall_clearance_m`, or where it
    is None, on a mesh extracted from a field (its appearance says `extracted_surface`),
    `cfg.fall_clearance_voxels` of its extraction voxel (the appearance's `voxel_m`), at most the
    snow's depth (`cfg.depth_m`, resolved for the scene); 0 on any other mesh, or when the voxel or
    the depth is unknown."""
    if cfg.fall_clearance_m is not None:
        return float(cfg.fall_clearance_m)
    voxel = getattr(scene.appearance, "voxel_m", None)
    if getattr(scene.appearance, "extracted_surface", False) and cfg.depth_m is not None and voxel is not None:
        return float(min(cfg.fall_clearance_voxels * voxel, cfg.depth_m))
    return 0.0


def surface_roughness(scene: "SceneView", cfg: "Snow") -> float:
    """Metres of rms noise the ball placement allows a planar layer (`Snow.surface_roughness_voxels`):
    that many voxels of the extraction on a mesh extracted from a field (its appearance says
    `extracted_surface` and gives `voxel_m`), 0 on any other mesh (the plain planarity test)."""
    voxel = getattr(scene.appearance, "voxel_m", None)
    if getattr(scene.appearance, "extracted_surface", False) and voxel is not None:
        return float(cfg.surface_roughness_voxels * voxel)
    return 0.0


AUTO_EXTRACTED_DEPTH = "linear"
"""What `Snow.depth_by_weight` "auto" is on a mesh extracted from a field: "linear" still: on the
fox (e6b1a6c, fill 2) "column" gains the head's top 16-42 % per view but puts 1.5 / 1.9 / 3.1 / 5.5x
the snow on the wall, 1.8-3.1x on its vertical part (`Snow.depth_by_weight`'s table)."""


def depth_mode(scene: "SceneView", cfg: "Snow") -> str:
    """`Snow.depth_by_weight` resolved for the scene: "amplitude", "linear" or "column";
    "auto" is `AUTO_EXTRACTED_DEPTH` where the scene is a mesh extracted from a field (its
    appearance says `extracted_surface` and gives the extraction's `voxel_m`; a splat scene's
    fused proxy is an extracted surface too, but keeps "amplitude"), else "amplitude"."""
    if cfg.depth_by_weight == "auto":
        app = scene.appearance
        extracted = bool(getattr(app, "extracted_surface", False)) and getattr(app, "voxel_m", None) is not None
        return AUTO_EXTRACTED_DEPTH if extracted else "amplitude"
    return cfg.depth_by_weight


def linear_depth(scene: "SceneView", cfg: "Snow") -> bool:
    """True where the scene's snow depth follows its weights ("linear" or "column",
    `depth_mode`), False on "amplitude"."""
    return depth_mode(scene, cfg) != "amplitude"


@dataclass(frozen=True)
class FieldFall:
    """The fall test against the trained field a scene was reconstructed from (`Snow.fall_test`):
    a flake reaches a point along a ray when the field's transmittance from `start_m` along it to
    the field's box stays at least `t_min` (`Snow.field_transmittance_min`), read in steps of
    `step_m` (the appearance's `transmittance`)."""

    appearance: Any
    start_m: float
    step_m: float
    t_min: float
    kind: str = "field"

    def blocked(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(N,) bool: rays (N, 3) along which the field stops the flake (transmittance < t_min)."""
        t = self.appearance.transmittance(origins, dirs, start_m=self.start_m, step_m=self.step_m, t_stop=self.t_min)
        return t < self.t_min

    def describe(self) -> dict:
        return {"start_m": self.start_m, "step_m": self.step_m, "transmittance_min": self.t_min}


@dataclass(frozen=True)
class EvidenceFall:
    """The roof test (`Snow.fall_evidence`): a flake reaches a point along a ray when the density
    the training photos attest (`shelter`: the appearance's `Shelter`, `field.shelter`) lets at
    least `t_min` through from `start_m` along the ray to the grid's box, and (`near_m` > 0) the
    scene's mesh (`caster`) has nothing along it from `clearance_m` to `near_m`
    (`Snow.evidence_near_m`: within a skin's depth of the surface the mesh is that skin at the
    mesh's finer voxel)."""

    shelter: Any
    start_m: float
    t_min: float
    caster: Any = None
    clearance_m: float = 0.0
    near_m: float = 0.0
    kind: str = "evidence"

    def blocked(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(N,) bool: rays (N, 3) along which the attested density, or the mesh within `near_m`, stops the flake."""
        out = self.shelter.transmittance(origins, dirs, start_m=self.start_m, t_min=self.t_min) < self.t_min
        if self.asks_mesh and len(out):
            o = np.asarray(origins, np.float32) + np.asarray(dirs, np.float32) * np.float32(self.clearance_m)
            out |= self.caster.occluded(o, np.asarray(dirs, np.float32), tmax=float(self.near_m - self.clearance_m))
        return out

    @property
    def asks_mesh(self) -> bool:
        """Whether `blocked` asks the mesh at all: a caster, and `near_m` beyond `clearance_m`
        (on the street the clearance, 0.15 m, is past the 0.10 m: review shelter-5)."""
        return self.caster is not None and self.near_m > self.clearance_m

    def describe(self) -> dict:
        out = {"start_m": self.start_m, "transmittance_min": self.t_min, "mesh_near_m": self.near_m if self.asks_mesh else 0.0,
               "mesh_near_from_m": self.clearance_m}
        if self.caster is not None and not self.asks_mesh:
            out["mesh_near_note"] = (f"not asked: fall_clearance {self.clearance_m:.4g} m is at or past evidence_near_m "
                                     f"{self.near_m:.4g} m")
        return {**out, **self.shelter.stats}


def field_fall(scene: "SceneView", cfg: "Snow") -> FieldFall | EvidenceFall | None:
    """The field test where `cfg.fall_test` asks for it ("auto": where the scene's appearance is a
    trained field, i.e. has `transmittance` and a `field_voxel_m`, read by a compiled pass
    (`fast_transmittance`: a voxel grid); on a hash field (whose reference transmittance would
    take minutes) the roof test (`EvidenceFall`) where `Snow.fall_evidence` asks for it and the run
    has training cameras; "field": the field's own transmittance on any trained field, else a ConfigError),
    None for the mesh test (Embree against the scene's triangles: meshes, splats, and a hash field
    under "auto" with `fall_evidence` off or no training cameras: `evidence_note` says which)."""
    from ...config import ConfigError

    if cfg.fall_test == "mesh":
        return None
    app = scene.appearance
    voxel = getattr(app, "field_voxel_m", None)
    if not callable(getattr(app, "transmittance", None)) or voxel is None:
        if cfg.fall_test == "field":
            raise ConfigError("snow.fall_test: 'field' needs a scene reconstructed as a field (a reconstruct run); "
                              "this scene has none: use 'auto' or 'mesh'")
        return None
    if cfg.fall_test == "auto" and not getattr(app, "fast_transmittance", False):
        if not cfg.fall_evidence or not callable(getattr(app, "shelter", None)):
            return None
        shelter = app.shelter(cells=int(cfg.evidence_cells), rays_per_cell=cfg.evidence_rays_per_cell, reach_t=cfg.evidence_reach_t,
                              share=cfg.evidence_share, enclosed=cfg.evidence_enclosed, cross_cos=cfg.evidence_cross_cos,
                              normal_blur=cfg.evidence_normal_blur, past_m=cfg.evidence_past_m)
        if shelter is None:
            return None
        near = cfg.evidence_past_m if cfg.evidence_near_m is None else float(cfg.evidence_near_m)
        return EvidenceFall(shelter, cfg.evidence_start_voxels * voxel, cfg.field_transmittance_min,
                            caster=scene.caster if near > 0 and scene.n_faces else None, clearance_m=fall_clearance(scene, cfg), near_m=near)
    return FieldFall(app, cfg.field_start_voxels * voxel, cfg.field_step_voxels * voxel, cfg.field_transmittance_min)


def evidence_note(scene: "SceneView", cfg: "Snow") -> str:
    """Why the roof test is not what the fall rays ask (for the manifest): where `fall_evidence` is
    on, why it is ignored (`fall_test` not "auto", a scene that is no reconstructed field, a
    voxel-grid field, a run with no training cameras: final read B4); where it is off, "off" on a
    hash field's scene under "auto" (the one place it would apply); "" otherwise."""
    app = scene.appearance
    field = callable(getattr(app, "shelter", None))
    voxel_grid = bool(getattr(app, "fast_transmittance", False))
    if not cfg.fall_evidence:
        return "off (fall_evidence false): the mesh test" if cfg.fall_test == "auto" and field and not voxel_grid else ""
    if cfg.fall_test != "auto":
        return f"fall_evidence ignored: fall_test {cfg.fall_test!r} (the roof test runs under 'auto')"
    if not field:
        return "fall_evidence ignored: the scene is not a reconstructed field (no training photos attest its density): the mesh test"
    if voxel_grid:
        return "fall_evidence ignored: a voxel-grid field keeps its own field test (the roof test is not measured there)"
    if not getattr(app, "training_cameras", None):
        return "no training cameras in the run: no density is attested, so the mesh test"
    return ""


def exposure_normals(scene: "SceneView", cfg: "Snow") -> np.ndarray:
    """(F, 3) float32 normals by which snow lies on each face of the scene (slope weight, fall
    visibility, painting): its own (`caster.face_normals`) with `exposure_smoothing` 0, else
    `smooth_face_normals` over that many rings (None: `EXTRACTED_EXPOSURE_PASSES` where the
    scene's appearance is an `extracted_surface`, else 0); with `exposure_sigma_radii` the
    Gaussian over space (`metric_face_normals`) instead, the rings' where its sum cancels."""
    from ...geometry.normals import metric_face_normals, smooth_face_normals

    passes = exposure_rings(scene, cfg)
    if passes == 0 or scene.n_faces == 0:
        mesh = scene.caster.face_normals
    else:
        mesh = smooth_face_normals(scene.vertices, scene.faces, passes)
    if cfg.exposure_sigma_radii is not None and scene.n_faces:
        from ...config import ConfigError

        if cfg.metaball_size_m is None:
            raise ConfigError("snow.exposure_sigma_radii: needs the metaball size, chosen for the scene first "
                              "(Snow.scene_sizes; SnowLayer does)")
        metric = metric_face_normals(scene.vertices, scene.faces, cfg.exposure_sigma_radii * cfg.metaball_size_m,
                                     cell_per_sigma=cfg.exposure_cells_per_sigma)
        flat = ~np.any(metric != 0, axis=1)  # the sum cancelled (a thin sheet's two sides): the rings'
        metric[flat] = mesh[flat]
        mesh = metric
    field = field_exposure_normals(scene, cfg)
    if field is None:
        return mesh
    # The field's normal where it lies in the hemisphere of the face's smoothed mesh normal (the
    # one "mesh" uses, not the face's own); the mesh's where the blurred field is flat or faces the
    # other way (a sheet facing down under the fur's top, or a floater: the field's up there put
    # snow on its underside, seen black from the front).
    keep_mesh = np.einsum("ij,ij->i", field, mesh) <= 0
    field[keep_mesh] = mesh[keep_mesh]
    return field


def exposure_record(scene: "SceneView", cfg: "Snow") -> dict:
    """What `exposure_normals` used, for the manifest: the mesh's normals ("own", "rings" with their
    count, or "space": the Gaussian over space with its sigma in metres and the fast path's cells per
    sigma), and whether the field's replace them where they can (`exposure_from`)."""
    from ...geometry.normals import METRIC_TRUNCATE

    passes = exposure_rings(scene, cfg)
    if cfg.exposure_sigma_radii is not None and cfg.metaball_size_m is not None:
        out = {"mesh_normals": "space", "sigma_m": float(cfg.exposure_sigma_radii * cfg.metaball_size_m),
               "sigma_radii": float(cfg.exposure_sigma_radii), "cell_per_sigma": float(cfg.exposure_cells_per_sigma),
               "truncate_sigmas": METRIC_TRUNCATE, "where_cancelled": f"rings ({passes})"}
    else:
        out = {"mesh_normals": "rings" if passes else "own", "rings": int(passes)}
    out["exposure_from"] = cfg.exposure_from
    # "auto" on a voxel-grid field (`smoothed_normals`): the field's normals win wherever they lie in
    # the mesh normals' hemisphere, so those (rings or space) only fill in where it is flat or turned
    out["field_normals"] = bool(cfg.exposure_from != "mesh" and callable(getattr(scene.appearance, "smoothed_normals", None)))
    return out


def exposure_rings(scene: "SceneView", cfg: "Snow") -> int:
    """The ring count `exposure_normals` smooths the mesh's normals over: `exposure_smoothing`, or
    where None `EXTRACTED_EXPOSURE_PASSES` on an `extracted_surface` and 0 on an authored mesh."""
    if cfg.exposure_smoothing is not None:
        return int(cfg.exposure_smoothing)
    return EXTRACTED_EXPOSURE_PASSES if getattr(scene.appearance, "extracted_surface", False) else 0


def field_exposure_normals(scene: "SceneView", cfg: "Snow") -> np.ndarray | None:
    """(F, 3) float32 normals of `Snow.exposure_from` "field" at the scene's face centroids (zero
    rows where the blurred field is flat), or None where the mesh's are to be used ("mesh", or
    "auto" on a scene that is not a voxel-grid field; "field" there: a ConfigError)."""
    from ...config import ConfigError

    if cfg.exposure_from == "mesh" or scene.n_faces == 0:
        return None
    fn = getattr(scene.appearance, "smoothed_normals", None)
    out = None
    if callable(fn):
        if cfg.metaball_size_m is None:
            raise ConfigError("snow.exposure_from: the field's normals need the metaball size, chosen for the scene first "
                              "(Snow.scene_sizes; SnowLayer does)")
        out = fn(scene.vertices[scene.faces].mean(axis=1), cfg.field_normal_radii * cfg.metaball_size_m)
    if out is None and cfg.exposure_from == "field":
        raise ConfigError("snow.exposure_from: 'field' needs a scene reconstructed as a voxel-grid field; "
                          "this scene has none: use 'auto' or 'mesh'")
    return out


def build_cover(scene: "SceneView", cameras: Sequence["Camera"], cfg: "Snow", *, seed: int, albedo_fn=None,
                face_normals: np.ndarray, clearance: float, field: FieldFall | None = None) -> SnowCover:
    """Steps 1-4 of the module docstring. Progress bars appear for steps that take > 1 s.
    face_normals: (F, 3) the normals snow lies by (`exposure_normals`, which the layer keeps);
    clearance: metres the fall-visibility rays start past the surface (`fall_clearance`, which the
    layer keeps for its painting too); field: the fall test against the scene's trained field
    (`field_fall`) instead of its mesh."""
    from tqdm import tqdm

    rng = np.random.default_rng([seed, 4])  # 4: this stream, independent of others
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    up = np.asarray(scene.up, np.float64)
    radii = nest_radii(cfg.metaball_size_m, cfg.nests, cfg.nest_ratio)
    r0 = float(radii[0])
    s0 = r0 / RADIUS_PER_CELL
    tau = tau_for_depth(cfg.depth_m, radius=r0, area_per_ball=s0 * s0)
    block_m = BLOCK_PER_RADIUS * r0
    far_m = cover_far_m(cfg, cameras)
    sky_dir = -fall_direction(cfg, up)
    caster = scene.caster
    fnorm = face_normals
    roughness = surface_roughness(scene, cfg)

    region = CoverRegion.build(scene.bounds, block_m, list(cameras), far_m) if scene.n_faces else None
    timings["region_s"] = time.perf_counter() - t0

    # --- 2. metaballs ---------------------------------------------------------------------
    t1 = time.perf_counter()
    fw = slope_weight(fnorm, up, cfg.max_slope_deg) if scene.n_faces else np.zeros(0)
    face_ids = np.flatnonzero(fw >= W_MIN)
    bar = tqdm(desc="snow: visibility", unit="pt", delay=1.0, leave=False)
    rays = [0]

    def weight_fn(smp: SurfaceSamples) -> np.ndarray:
        w = slope_weight(smp.normals, up, cfg.max_slope_deg)
        sel = np.flatnonzero(w >= W_MIN)
        bar.total = (bar.total or 0) + len(sel)
        v = fall_visibility(caster, smp.points[sel], smp.normals[sel], sky_dir, k=cfg.visibility_rays,
                            cone_rad=np.radians(cfg.visibility_cone_deg), rng=rng, progress=bar, clearance_m=clearance,
                            field=field)
        rays[0] += len(sel) * cfg.visibility_rays
        out = np.zeros(len(smp))
        out[sel] = w[sel] * v
        return out

    keep = (lambda p: region.contains(p, dilated=True)) if region is not None else None
    if len(face_ids):  # metaballs on open ground are ~1 per (R_0 / RADIUS_PER_CELL)^2 of area in view
        tri = scene.vertices[scene.faces[face_ids]].astype(np.float64)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        if keep is not None:
            area = area * keep(tri.mean(1))
        check_fits("snow.metaball_size_m", float(area.sum()) / (s0 * s0) * BYTES_PER_BALL,
                   f"{float(area.sum()) / (s0 * s0):.3g} metaballs of {r0:g} m", hint="raise metaball_size_m")
    balls, nstats = nested_voxel_sampling(scene.vertices, scene.faces, fnorm, radii=radii, up=up,
                                          weight_fn=weight_fn, rng=rng, face_ids=face_ids, keep_fn=keep,
                                          roughness_m=roughness, where="snow.metaball_size_m")
    bar.close()
    mode = depth_mode(scene, cfg)
    weights = balls.sigmas
    if mode == "linear" and len(balls):
        balls = replace(balls, sigmas=amplitude_for_weight(balls.sigmas, depth_per_radius=cfg.depth_m / r0, knee=cfg.depth_knee).astype(np.float32))
    elif mode == "column" and len(balls):
        # the density is the surface's shape alone (every ball 1); the weights set the depth
        # through their mean at each point (`column_height`), not through the density
        balls = replace(balls, sigmas=np.ones(len(balls), np.float32))
    timings["metaballs_s"] = time.perf_counter() - t1
    grey = ball_greyscale(scene, balls, albedo_fn)
    grid = MetaballGrid.build(balls.centres, balls.radii, balls.sigmas, balls.normals, grey)

    # --- 3. the cover's surface -------------------------------------------------------------
    t2 = time.perf_counter()
    amp = (MetaballGrid.build(balls.centres, balls.radii, balls.sigmas, balls.normals, weights if mode == "column" else balls.sigmas)
           if mode != "amplitude" else None)
    fill = cfg.column_fill_roughness * roughness if mode == "column" else 0.0
    verts, faces, n_blocks, cells_hist = _extract(grid, balls, tau, cfg, cameras, block_m, region, radii, amp,
                                                  column=mode == "column", fill=fill)
    timings["marching_cubes_s"] = time.perf_counter() - t2

    # --- 4. per-vertex shading --------------------------------------------------------------
    t3 = time.perf_counter()
    if len(verts):
        rad, vn, vg, vs = shade_points(grid, caster, verts, cfg, scene)
    else:
        rad, vn, vg, vs = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), np.zeros(0, np.float32),
                           np.zeros(0, np.float32))
    timings["shading_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0
    stats = {
        "tau_snow": tau, "far_m": far_m, "fall_dir": [float(x) for x in -sky_dir], "nest_radii_m": [float(r) for r in radii],
        "samples_per_nest": nstats.samples, "weighted_per_nest": nstats.weighted, "balls_per_nest": nstats.balls,
        "visibility_rays": rays[0], "roughness_m": roughness, "depth_by_weight": mode, "blocks": n_blocks, "cells_per_block": cells_hist,
        "vertices": int(len(verts)), "triangles": int(len(faces)), "timings": timings,
    }
    return SnowCover(balls, grid, tau, verts, faces, vn, vg, vs, rad, region, far_m, stats, depth_by_weight=mode, fill_m=fill)


def height_field(f: np.ndarray, *, radius: float, peak: float | np.ndarray) -> np.ndarray:
    """D(sigma) = R_0 sqrt(1 - (sigma / peak)^(1/4)), 0 where sigma >= peak: a monotone remap of
    the density under which a flat layer of largest balls reads exactly its height z above the
    surface (invert flat_layer_field). {sigma = tau} is {D = depth}; marching cubes interpolates
    D linearly, which is exact on open ground, where sigma itself is a quartic in z (linear
    interpolation of sigma on a 25 cm lattice put a 15 cm cover 4 cm too low)."""
    u = np.clip(np.asarray(f, np.float64) / peak, 0.0, 1.0)
    return radius * np.sqrt(1.0 - u**0.25)


def amplitude_remap(f: np.ndarray, amplitude: np.ndarray, *, radius: float, peak: float,
                    tau: float) -> tuple[np.ndarray, np.ndarray]:
    """`height_field` for balls whose amplitudes a are not 1 (`Snow.depth_by_weight` "linear"),
    in two parts: (D_a(sigma), D_a(tau)), D_a the remap of a flat layer of amplitude a (the
    balls' local mean amplitude at each point; 0 on the layer's support). D_a(sigma) - D_a(tau)
    + depth is at a fixed a a monotone remap of sigma, so {it = depth} is {sigma = tau} exactly,
    and over a flat layer of amplitude a it is z - (its depth) + depth, linear in z, as
    `height_field` is for a = 1 (where the two agree). With the plain remap a layer of a = 0.75
    (weight 1/2) came out at 1.2 cm on a 10 cm lattice instead of 3."""
    top = np.clip(np.asarray(amplitude, np.float64), 1e-6, None) * peak
    return height_field(f, radius=radius, peak=top), height_field(tau, radius=radius, peak=top)


def column_top(weight: np.ndarray, *, depth: float, fill: float = 0.0) -> np.ndarray:
    """The "column" cover's top over the balls' mean surface at weight w, metres: h = w x depth
    where h >= fill (a volume h per area over bumps of amplitude fill is h above their mean once it
    buries them: the integral of (t - z) over a zero-mean surface is t), else 2 h - fill (under the
    bumps' tops: inside the object from h < fill / 2). Continuous in w, -fill at w = 0, and depth at
    w = 1 whatever the fill (`depth_m` is the height over open, fully exposed ground)."""
    h = np.clip(np.asarray(weight, np.float64), 0.0, 1.0) * depth
    return np.where(h >= fill, h, 2.0 * h - fill)


COLUMN_FOOT_DENSITY = 1.2
"""Under "column" depths the height is read negative under the support (the slab the marching
cubes' cells are sized for) only where the amplitude-1 density at the point's foot on the balls'
surface (`column_inputs`) exceeds this: a layer (a flat one's is the peak, 2.4; the full cover's
tau 1.65), not a lone ball (whose density peaks at 1) nor past a thin part's edge (half a layer's
there), and only under a layer whose top clears its surface (as "linear" flips only where the layer
holds snow); elsewhere under the plane the envelope reaches down the coat's own top only. (Without
the top > 0 condition a weak layer kept a 2-depth slab under itself, seen through the fox's thin
sheets: fill 2, view 0 / 21 / 37 / 39, the vertical wall 1.36 / 0.89 / 4.02 / 3.92 % against
0.97 / 0.74 / 3.08 / 2.51 under the D' + s gate.) Replaces a
tolerance on D' + s (review MEDIUM 1): at 1 depth it left a lens under weak lone balls (2377 /
5177 voxels of an 81^3 lattice at w = 0.2 / 0.05, 1.2-3 cm under the plane on the fox); at 0.25
or 0.5 it opened holes on a curved cap (0.9-4.2 % over a 0.3 m sphere with 0.2 m balls). With
this gate (/work/s13/snow/foot.py): no voxel inside at w = 0.5 / 0.2 / 0.05; the cap's missing rays
0.0 / 0.0 / 0.2 / 0.2 % at 4 lattice phases (as ungated). Not fixed: a 1 cm plate's hang under its
own edge, where the flip ends, 6.5 cm under the top at w = 0.2 (7.6 at 0.5; 10 cm cells): that needs
the slab to scale with the weight, and finer cells where it does."""


def column_inputs(grid: MetaballGrid, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What `column_height` reads at points (N, 3) from balls of amplitude 1 with their weights
    as attribute: (density f, side s, mean weight w, the density at the point's foot p - s g/|g|,
    g the density's gradient: on the balls' surface under or over the point), each (N,) float64."""
    f, g, side, w = grid.evaluate(points)
    gn = np.linalg.norm(g, axis=1, keepdims=True)
    foot = np.asarray(points, np.float64).reshape(-1, 3) + np.abs(side)[:, None] * np.where(gn > 0, g / np.maximum(gn, 1e-300), 0.0)
    return f, side, w, grid.evaluate(foot)[0]


def column_height(f: np.ndarray, side: np.ndarray, weight: np.ndarray, foot: np.ndarray, *, radius: float,
                  peak: float, depth: float, fill: float = 0.0) -> np.ndarray:
    """The "column" cover (`Snow.depth_by_weight`) as a signed distance, metres, > 0 inside:
    min(top - s, depth - D'), top = `column_top`(w). s: the balls' kernel-weighted height
    above their own surface (`MetaballGrid.evaluate`'s side: exactly the height z over a flat
    layer, linear through the support); w: their kernel-weighted mean weight; D' the
    `height_field` of the same balls' density at amplitude 1 (the surface's shape alone), read
    negative under the surface down to 2 depth - top (as the "linear" remap: the solid is 2 depth
    thick whatever w, so the marching cubes cells, sized for that, always hold a vertex inside),
    and only where the density at the foot (`column_inputs`) says a layer (`COLUMN_FOOT_DENSITY`).
    The first term puts the top at `column_top` over the surface: continuous in w, and
    layers that overlap (a fur's stacked sheets) average their weights instead of adding their
    snow. fill: the snow that fills the surface's bumps before it shows
    (`Snow.column_fill_roughness`); a top under the surface lies inside the object. The second
    is the full cover's envelope: it rounds a layer's edges (a lone ball, whose density peaks at
    1 < tau, holds none). Over a flat layer of weight w it is top - z from z = top - 2 depth up
    (the test). Every input (...,) float64."""
    s = np.asarray(side, np.float64)
    top = column_top(weight, depth=depth, fill=fill)
    d = height_field(f, radius=radius, peak=peak)
    under = s < 0
    flip = under & (np.asarray(foot, np.float64) > COLUMN_FOOT_DENSITY) & (top > 0) & (d < 2.0 * depth - top)
    # elsewhere under the plane (beside a layer: a thin part's edge; under one that holds no snow,
    # top <= 0) the envelope reaches down only the coat's own top, not the full cover's depth
    return np.minimum(top - s, np.where(flip, depth + d, np.where(under, np.minimum(top, depth), depth) - d))


def _extract(grid: MetaballGrid, balls: Metaballs, tau: float, cfg: "Snow", cameras, block_m: float,
             region: CoverRegion | None, radii: np.ndarray, amplitude_grid: MetaballGrid | None = None,
             column: bool = False, fill: float = 0.0):
    """Sparse marching cubes over the blocks the balls reach, resolution per block.
    amplitude_grid: the same balls with their amplitudes as attribute, for balls whose amplitude
    is not 1 (`amplitude_remap`); None: the plain remap (`height_field`). column: amplitude_grid
    holds balls of amplitude 1 with their weights as attribute (`column_height`, with fill)."""
    from tqdm import tqdm

    if len(balls) == 0 or region is None:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), 0, {}
    c = balls.centres.astype(np.float64)
    r = balls.radii.astype(np.float64)
    lo = np.floor((c - r[:, None] - region.origin) / block_m).astype(np.int64)
    hi = np.floor((c + r[:, None] - region.origin) / block_m).astype(np.int64)
    # a ball (diameter < block) overlaps at most 2 blocks per axis: the 8 corner combinations
    corners = [np.where(np.array(m, bool), hi, lo) for m in np.ndindex(2, 2, 2)]
    allb = np.concatenate(corners)
    allr = np.tile(r, 8)
    dims = np.asarray(region.inside.shape, np.int64) + 2
    key = ((allb[:, 0] + 1) * dims[1] + (allb[:, 1] + 1)) * dims[2] + (allb[:, 2] + 1)
    ukey, inv = np.unique(key, return_inverse=True)
    rmin = np.full(len(ukey), np.inf)
    np.minimum.at(rmin, inv, allr)
    first = np.zeros(len(ukey), np.int64)
    first[inv[::-1]] = np.arange(len(inv))[::-1]
    blocks = allb[first]
    # finest pixel footprint at each block: distance to the nearest camera centre
    centres = region.origin + (blocks + 0.5) * block_m
    if cameras:
        from scipy.spatial import cKDTree

        eyes = np.array([cam.origin for cam in cameras])
        dist, _ = cKDTree(eyes).query(centres)
        dist = np.maximum(dist - block_m * np.sqrt(3) / 2, 0.0)
        h_vis = dist * finest_pixel_angle(cameras) * CELL_PIXELS
    else:
        h_vis = np.full(len(blocks), np.inf)
    # the coarsest cell that still puts a lattice vertex inside the block's thinnest layer
    # (nest k is depth * R_k / R_0 thick on each side of its surface), where that layer spans
    # more than a pixel: thinner ones are below what the camera path can see
    d_k = cfg.depth_m * rmin / radii[0]
    h_thin = np.where(d_k > h_vis / CELL_PIXELS, CELL_PER_THICKNESS * d_k, np.inf)
    h = np.minimum(np.clip(h_vis, CELL_MIN_PER_RADIUS * rmin, 0.5 * radii[0]), np.maximum(h_thin, CELL_MIN_PER_RADIUS * rmin))
    n = 2 ** np.round(np.log2(block_m / h)).astype(np.int64)  # nearest power of two
    n = np.clip(n, MIN_CELLS, MAX_CELLS)
    d_thin = cfg.depth_m * cfg.nest_ratio ** (cfg.nests - 1)
    r0 = float(radii[0])
    peak = float(flat_layer_field(0.0, radius=r0, area_per_ball=(r0 / RADIUS_PER_CELL) ** 2))

    def field_fn(p):
        # the amplitude grid is the same balls with their amplitudes for attribute: one pass
        # Inside the slab under the surface, read the height as negative: D is then linear
        # through the surface (|z| is not), so a cell with a vertex just under the ground puts
        # the cover at its depth; no point changes side of the level, so the surface is the same.
        if column:
            f, side, amplitude, foot = column_inputs(amplitude_grid, p)
            return column_height(f, side, amplitude, foot, radius=r0, peak=peak, depth=cfg.depth_m, fill=fill) - cfg.depth_m, \
                side > -KEEP_BELOW * d_thin
        f, _, side, amplitude = (grid if amplitude_grid is None else amplitude_grid).evaluate(p)
        if amplitude_grid is None:
            h = height_field(f, radius=r0, peak=peak)
            h = np.where((side < 0) & (h < cfg.depth_m), -h, h)
        else:
            # "linear": only D_a flips, not the offset depth - D_a(tau): at the support D_a is 0,
            # so the remap stays continuous there whatever a (flipping the whole height made a
            # jump of 2 (1 - w) depth, and a cover that vanished or doubled with the lattice's
            # phase). Flipped only where the local layer holds snow (D_a(tau) > 0; else a support
            # with none would get a skin where side changes sign) and down to 2 depth - D_a(tau)
            # under it, so the solid is 2 depth thick whatever w, as the plain one (the cells are
            # sized for that, CELL_PER_THICKNESS); below, its closing underside, under the support
            d_a, d_tau = amplitude_remap(f, amplitude, radius=r0, peak=peak, tau=tau)
            flip = (side < 0) & (d_tau > 0) & (d_a < 2.0 * cfg.depth_m - d_tau)
            h = np.where(flip, -d_a, d_a) - d_tau + cfg.depth_m
        return -h, side > -KEEP_BELOW * d_thin

    bar = tqdm(total=len(blocks), desc="snow: cover mesh", unit="block", delay=1.0, leave=False)
    verts, faces = sparse_marching_cubes(field_fn, blocks, n, origin=region.origin, block_m=block_m,
                                         level=-cfg.depth_m, progress=bar)
    bar.close()
    hist = {int(k): int(v) for k, v in zip(*np.unique(n, return_counts=True))}
    return verts, faces, int(len(blocks)), hist
