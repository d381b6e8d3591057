"""`Flood.prepare` as pure stages, each a function of its inputs only, each testable alone.

    ground_plane      the scene's ground: given, the scene frame's z = 0, or fitted (RANSAC)
    water_level       the level above it: given, or the default for what the ground is
    support_water     on a table top: the cells its surface covers, where the water stands
    wind_in_plane     the config's world wind (x, y), projected into the level plane's (e1, e2)
    wave_field        the seeded wave field on the level plane
    water_optics      the config's optics as the kernels read them
    basin_height_map  basin mode: the ground's height over the plane, one downward ray a cell
    basin_sources     basin mode: the cells the water comes from (None: the map's border)
    basin_wet         basin mode: where water stands, the flood fill grown by one cell
    water_surface     the surface the frame's water kernels trace

The viewer's level and amplitude sliders call `wave_field` and `basin_wet` on the layer's stored
ground and height map, so what they show is what `prepare` would make.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ...config import ConfigError, check_fits
from ...contracts import Intersector, SceneView
from ...conventions import GROUND_LABELS, LABELS
from ...geometry.basin import BYTES_PER_CELL, MAX_PEEL_LAYERS, NO_GROUND, UPWARD_COS, HeightMap, flood_fill
from ...geometry.planes import Plane, PlaneFit, fit_ground_plane, inside_convex
from ...geometry.scene_frame import TABLE_CLOSE_SPACINGS, covered_outline
from ...physics.waves import WaveField, WaveSpec, make_wave_field
from ...rays import spawn_ray
from .water import WaterOptics, WaterSurface, plane_extent

if TYPE_CHECKING:  # pragma: no cover
    from .flood import Flood


def ground_plane(cfg: "Flood", scene: SceneView, *, seed: int) -> tuple[Plane, PlaneFit | None, str | None]:
    """The ground the water level is measured from -> (plane oriented toward the sky, the RANSAC
    fit or None, where it came from when neither fitted nor given)."""
    up = np.asarray(scene.up, np.float64)
    if cfg.ground_plane is not None:
        ground = Plane(np.asarray(cfg.ground_plane[:3]), cfg.ground_plane[3])
        if abs(ground.normal @ up) < 1e-3:
            raise ConfigError("flood.ground_plane: the normal is horizontal; a vertical plane holds no water")
        if ground.normal @ up < 0:  # orient toward the sky
            ground = Plane(-ground.normal, -ground.offset)
        return ground, None, None
    if getattr(scene, "ground_reference", "floor") != "floor":
        # No floor below the cameras: the level is relative to what the scene has, z = 0 of its
        # scene frame (its lowest surface: a head on a wall; a table top: a book on a table),
        # level in the world (a RANSAC fit of the table's faces tilts with the object's edges),
        # and describe() says so.
        return Plane(up, 0.0), None, f"scene frame: z = 0 is the scene's {scene.ground_reference.replace('_', ' ')}"
    fit = fit_ground_plane(scene.vertices, scene.faces, scene.face_labels, up=up, seed=seed,
                           where="flood.ground_plane", scene_name=scene.name)
    return fit.plane, fit, None


DEFAULT_LEVEL_M = 0.4
"""The level above a floor (or a scene's lowest surface) where none is given, metres: knee-deep."""
TABLETOP_LEVEL_SHARE = 0.25
"""On a table top the default level is this share of the height of what stands on it (its
TABLETOP_TOP_PERCENTILE-th percentile, by area): water over the table that leaves most of the
object standing out of it. A table top's metres rest on an assumed camera distance
(`scene_frame.ASSUMED_TABLETOP_DISTANCE_M`) and its cameras are a few tenths of a metre above it:
0.4 m would put them under water, and the level stated in the scene's own heights keeps the
picture the same whatever the distance assumed."""
TABLETOP_TOP_PERCENTILE = 90.0
SUPPORT_NORMAL_COS = 0.866
"""Faces at least this much up-facing (30 deg) count as the table top's surface."""
SUPPORT_PERCENTILES = (1.0, 99.0)
"""The table top's rectangle: these percentiles of its faces' centres, by area (a stray sheet aside)."""
SUPPORT_TOLERANCE = 0.01
"""A face lies on the table top within this share of the scene's box diagonal (`support_tolerance`)."""
SUPPORT_CELLS = 96
SUPPORT_SAMPLES_PER_CELL = 8
SUPPORT_MAX_SAMPLES = 400_000
SUPPORT_MIN_COVER = 0.25
SUPPORT_CLOSE_CELLS = 2
"""The table top's water grid (`support_water`): cells along its longer side; area-uniform samples
a covered cell gets (at most SUPPORT_MAX_SAMPLES in all); the share of those a cell needs to be
table; the gaps (cells) closed between table cells."""


def _face_geometry(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (F, 3), unit normals (F, 3) and areas (F,) of triangles (F, 3, 3), float64."""
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    return tri.mean(1), cross / np.maximum(2 * area, 1e-300)[:, None], area


def _weighted_percentile(x: np.ndarray, w: np.ndarray, q) -> np.ndarray:
    """Percentiles q (in 0..100) of x (N,) weighted by w (N,) (the lower value at each step)."""
    order = np.argsort(x)
    c = np.cumsum(w[order])
    return x[order][np.minimum(np.searchsorted(c, np.asarray(q, np.float64) / 100.0 * c[-1]), len(x) - 1)]


class SupportFaces(NamedTuple):
    """The scene's faces on a table top (`support_faces`): xy (K, 2) their centres in the ground's
    (e1, e2) frame relative to its origin, areas (K,), on (F,) the mask over all faces; and of all
    faces, centres (F, 3) and areas (F,), and low/high (F,) their lowest and highest corner's height
    above the ground."""

    xy: np.ndarray
    areas: np.ndarray
    on: np.ndarray
    centres: np.ndarray
    face_areas: np.ndarray
    low: np.ndarray
    high: np.ndarray


def support_faces(scene: SceneView, ground: Plane, tolerance: float) -> SupportFaces:
    """The scene's faces on `ground` (up-facing, centre within `tolerance` of it), once for the
    level (`water_level`) and the water (`support_water`) of one flood."""
    tri = np.asarray(scene.vertices, np.float64)[np.asarray(scene.faces, np.int64)]
    c, n, a = _face_geometry(tri)
    h = ground.signed_distance(c)
    on = (n @ ground.normal >= SUPPORT_NORMAL_COS) & (np.abs(h) <= tolerance) & (a > 0)
    e1, e2 = ground.frame()
    rel = c[on] - ground.origin
    corners = ground.signed_distance(tri.reshape(-1, 3)).reshape(-1, 3)
    return SupportFaces(np.stack([rel @ e1, rel @ e2], 1), a[on], on, c, a, corners.min(1), corners.max(1))


def standing_reach(low: np.ndarray, high: np.ndarray, gap: float) -> float:
    """How high what stands on a table reaches: of faces spanning heights low..high (K,) above it,
    those that rise from it without a gap wider than `gap` (an object's sides span every height from
    the table to its top; a ceiling, or a lamp hung over the table, is separated from it by air) ->
    the top of that run. The run starts at the table's band (heights up to gap) and each face must
    start within gap of the run so far, so the first may start up to 2 gap above the table; gap
    where none does."""
    if len(low) == 0:
        return float(gap)
    order = np.argsort(low)
    lo, hi = low[order], high[order]
    reach = np.maximum.accumulate(np.maximum(hi, gap))
    before = np.concatenate([[gap], reach[:-1]])
    cut = np.flatnonzero(lo > before + gap)
    if not len(cut):
        return float(reach[-1])
    return float(reach[cut[0] - 1]) if cut[0] > 0 else float(gap)


def water_level(cfg: "Flood", scene: SceneView, ground: Plane, reference: str,
                faces: SupportFaces | None = None) -> tuple[float, str]:
    """The level above `ground` (metres) and how it was chosen: the config's; DEFAULT_LEVEL_M
    above a floor or a lowest surface; on a table top (`reference` "tabletop"), whatever the
    source of its scale, TABLETOP_LEVEL_SHARE of the height of what stands on it (the faces above
    it over its rectangle that rise from it without a gap, `standing_reach`: not a ceiling or a
    lamp over it), or of the table's own size where nothing stands on it. faces: the table's
    `support_faces`, computed here where not given."""
    if cfg.level_m is not None:
        return float(cfg.level_m), "given"
    if reference != "tabletop" or scene.n_faces == 0:
        return DEFAULT_LEVEL_M, "default"
    tol = support_tolerance(scene)
    sf = support_faces(scene, ground, tol) if faces is None else faces
    xy, wa, on, c, a = sf.xy, sf.areas, sf.on, sf.centres, sf.face_areas
    h = ground.signed_distance(c)
    e1, e2 = ground.frame()
    rel = c - ground.origin
    px, py = rel @ e1, rel @ e2
    # no faces on the table top (a coarse fused mesh): the size of the whole scene along it
    size = float(np.hypot(np.ptp(px), np.ptp(py)))
    # what stands on the table is read inside the convex outline whatever `table_outline` the water
    # keeps to: "covered" drops a cluster of the table's points at a small closing radius, and what
    # stands between the clusters (the bible's book) would no longer count (session 18 final read A1:
    # the bible's level 0.0171 m convex, 0.0035 m covered at 4 spacings)
    oxy = seen_outline(scene, ground)
    if oxy is not None:
        # the table its capture's points outline, not only the patches of it the mesh holds (final read A4)
        over = inside_convex(np.stack([px, py], 1), oxy) & ~on & (h > 0) & (a > 0)
        size = float(np.hypot(*np.ptp(oxy, axis=0)))
    elif len(xy) >= 3:
        xr, yr = (_weighted_percentile(xy[:, k], wa, SUPPORT_PERCENTILES) for k in (0, 1))
        over = (px >= xr[0]) & (px <= xr[1]) & (py >= yr[0]) & (py <= yr[1]) & ~on & (h > 0) & (a > 0)
        size = float(np.hypot(xr[1] - xr[0], yr[1] - yr[0]))
    else:
        over = None
    if over is not None:
        over &= sf.low <= standing_reach(sf.low[over], sf.high[over], tol)
        if over.sum() >= 3:
            top = float(_weighted_percentile(h[over], a[over], TABLETOP_TOP_PERCENTILE))
            return (TABLETOP_LEVEL_SHARE * top,
                    f"default on a table top: {TABLETOP_LEVEL_SHARE:g} of the height of what stands on it "
                    f"({top:.3g} m, its {TABLETOP_TOP_PERCENTILE:g}th percentile by area)")
    return (TABLETOP_LEVEL_SHARE * 0.1 * size,
            f"default on a table top with nothing standing on it: {TABLETOP_LEVEL_SHARE * 0.1:g} of its size ({size:.3g} m)")


class SupportWater(NamedTuple):
    """Where water stands on a table top (`support_water`): extent (2, 2) the bounding rectangle
    (min, max corners in the level plane's frame, relative to its origin, as `plane_extent`), and
    the cells of `wet_map` the table's surface covers, `wet` (nx, ny) bool."""

    extent: np.ndarray
    wet_map: HeightMap
    wet: np.ndarray
    outline: np.ndarray | None = None
    """(K, 2) the table's outline from its capture's own points in the plane's coordinates
    (`seen_outline`), where water stands too, tested exactly; None without one."""
    outline_convex: bool = True
    """Whether `outline` is convex (`inside_convex` tests it) or not (`inside_polygon`)."""


def support_water(scene: SceneView, ground: Plane, *, seed: int = 0, faces: SupportFaces | None = None,
                  outline: str = "convex", close: float = TABLE_CLOSE_SPACINGS) -> SupportWater | None:
    """On a table top: the cells of a grid over it (SUPPORT_CELLS along its longer side) that its
    faces cover (at least SUPPORT_MIN_COVER of the area-uniform samples a covered cell gets, at
    SUPPORT_SAMPLES_PER_CELL a cell), closed over gaps of SUPPORT_CLOSE_CELLS and with the holes
    the objects on it leave filled, within the scene's box; None where it has no faces. The water
    stands on the table, whatever its shape or its turn in the plane's frame, not out in the air
    past its edge. Coordinates along ground.frame() are those of any plane parallel to it.
    faces: the table's `support_faces`, computed here where not given.
    Where the scene knows the table's outline from the capture's own points (`seen_table`: a
    reconstruction whose mesh holds little of a textureless table; the bible's holds 2 % of it)
    and the ground is its z = 0, water stands inside that outline too (`SupportWater.outline`,
    tested exactly where the water is asked: no staircase of cells at its rim), and the grid and
    the extent span it. outline, close: which outline (`seen_outline`)."""
    from scipy import ndimage

    from ...geometry.scene_frame import sample_surface

    sf = support_faces(scene, ground, support_tolerance(scene)) if faces is None else faces
    xy, wa, on = sf.xy, sf.areas, sf.on
    e1, e2 = ground.frame()
    oxy = seen_outline(scene, ground, outline, close)
    if len(xy) < 3 and oxy is None:
        return None
    box = plane_extent(ground, scene.bounds)
    spans = [np.ptp(oxy, axis=0)] if oxy is not None else []
    if len(xy) >= 3:
        spans.append([_weighted_percentile(xy[:, k], wa, SUPPORT_PERCENTILES[1]) - _weighted_percentile(xy[:, k], wa, SUPPORT_PERCENTILES[0])
                      for k in (0, 1)])
    span = max(float(np.max(sp)) for sp in spans)
    if not span > 0:
        return None
    cell = float(span) / SUPPORT_CELLS  # sized by the table's bulk, a stray sheet aside
    corners = np.asarray(scene.vertices, np.float64)[np.asarray(scene.faces, np.int64)[on]].reshape(-1, 3) - ground.origin
    cxy = np.stack([corners @ e1, corners @ e2], 1)
    if oxy is not None:  # the outline is where the table was seen, past the mesh's box too
        cxy = np.concatenate([cxy, oxy])
        box = np.stack([np.minimum(box[0], oxy.min(0)), np.maximum(box[1], oxy.max(0))])
    # the grid spans every face on it (a turned table's corners stick out of its percentiles)
    lo = np.maximum(cxy.min(0), box[0]) - cell
    hi = np.minimum(cxy.max(0), box[1]) + cell
    n = np.minimum(np.ceil((hi - lo) / cell).astype(np.int64), 4 * SUPPORT_CELLS)
    counts = np.zeros(tuple(n), np.int64)
    wet = np.zeros(tuple(n), bool)
    if len(xy) >= 3:
        rng = np.random.default_rng([int(seed), 0x7AB1E])
        k = int(min(SUPPORT_MAX_SAMPLES, SUPPORT_SAMPLES_PER_CELL * wa.sum() / cell**2))
        pts, _ = sample_surface(scene.vertices, np.asarray(scene.faces, np.int64)[on], k, rng)
        rel = pts - ground.origin
        ij = np.floor((np.stack([rel @ e1, rel @ e2], 1) - lo) / cell).astype(np.int64)
        ij = ij[((ij >= 0) & (ij < n)).all(1)]
        np.add.at(counts, (ij[:, 0], ij[:, 1]), 1)
        per_cell = k * cell**2 / wa.sum()  # what a covered cell gets on average
        wet = counts >= max(1.0, SUPPORT_MIN_COVER * per_cell)
        wet = ndimage.binary_fill_holes(ndimage.binary_closing(wet, iterations=SUPPORT_CLOSE_CELLS) | wet)
    wet_map = HeightMap(ground, float(lo[0]), float(lo[1]), cell, np.zeros(tuple(n)))
    return SupportWater(np.stack([lo, lo + n * cell]), wet_map, wet, oxy, outline == "convex")


def seen_outline(scene: SceneView, ground: Plane, shape: str = "convex", close: float = TABLE_CLOSE_SPACINGS) -> np.ndarray | None:
    """The scene's table outline in `ground`'s plane coordinates (K, 2; `Plane.frame`) where
    `ground` is its z = 0 (the scene frame's table top, not a plane the flood was given), else None:
    shape "convex", its `seen_table` (the convex hull of the table's points); "covered", the cells
    those points (`seen_table_points`) cover, closed by `close` spacings (`covered_outline`)."""
    outline = getattr(scene, "seen_table", None)
    if outline is None or len(outline) < 3:
        return None
    up = np.asarray(scene.up, np.float64)
    if ground.normal @ up < 1.0 - 1e-9 or abs(ground.offset) > 1e-9:
        return None
    e1, e2 = ground.frame()
    if shape == "covered":
        pts = getattr(scene, "seen_table_points", None)
        if pts is None or len(pts) < 3:
            raise ConfigError("flood.table_outline: 'covered' needs the table's points (Scene.seen_table_points); "
                              "this scene has only their convex outline")
        rel = np.asarray(pts, np.float64) - ground.origin
        return covered_outline(np.stack([rel @ e1, rel @ e2], 1), close_spacings=float(close))
    rel = np.asarray(outline, np.float64) - ground.origin
    return np.stack([rel @ e1, rel @ e2], 1)


def support_tolerance(scene: SceneView) -> float:
    """How far (metres) a face's centre may lie from a table top and be on it: SUPPORT_TOLERANCE
    of the scene's box diagonal (a fused surface's noise; a chair seat or a shelf is further)."""
    return SUPPORT_TOLERANCE * float(np.linalg.norm(np.ptp(np.asarray(scene.bounds, np.float64), axis=0)))


def wind_in_plane(wind_dir: tuple[float, ...], level_plane: Plane) -> np.ndarray:
    """World wind (x, y) -> (2,) its direction in the plane's (e1, e2) frame; (1, 0) where the
    wind is along the plane's normal (a tilted plane): any direction serves."""
    e1, e2 = level_plane.frame()
    w3 = np.array([wind_dir[0], wind_dir[1], 0.0])
    wind = np.array([w3 @ e1, w3 @ e2])
    if np.linalg.norm(wind) < 1e-9:
        wind = np.array([1.0, 0.0])
    return wind


def wave_field(cfg: "Flood", level_plane: Plane, *, seed: int) -> WaveField:
    """The seeded wave field the config draws on `level_plane`."""
    wind = wind_in_plane(cfg.wind_dir, level_plane)
    spec = WaveSpec(cfg.wave_frequency_per_m, cfg.wave_amplitude_m, tuple(wind), int(cfg.n_waves))
    return make_wave_field(spec, seed=seed)


def water_optics(cfg: "Flood") -> WaterOptics:
    return WaterOptics(np.asarray(cfg.color, np.float32), float(cfg.beta_c_per_m), float(cfg.ior),
                       float(cfg.lobe_sharpness), None if cfg.reflectance is None else float(cfg.reflectance),
                       int(cfg.lobe_points), cfg.lobe_rule)


def basin_height_map(caster: Intersector, face_labels: np.ndarray, plane: Plane, bounds: np.ndarray, *,
                     cell_m: float = 0.25, where: str = "flood.basin_cell_m") -> HeightMap:
    """Sample the ground's height above `plane` with one downward ray per cell centre.

    The rays pass through what is not ground (roofs, bridges, cars, trees: water flows under them,
    up to `geometry.basin.MAX_PEEL_LAYERS` layers) until they reach a ground-labelled face; a scene
    without ground labels takes the first upward-facing surface. caster: Embree over the scene
    mesh; face_labels (F,) of its faces; bounds (2, 3) the scene's box. Rays start above the
    highest corner and travel along -plane.normal.
    """
    e1, e2 = plane.frame()
    n = plane.normal
    lo, hi = np.asarray(bounds, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    rel = corners - plane.origin
    cx, cy, ch = rel @ e1, rel @ e2, rel @ n
    x0, y0 = float(cx.min()), float(cy.min())
    # The map's size is known before anything is allocated: refuse one that cannot fit.
    fx, fy = float(np.ceil((cx.max() - x0) / cell_m)), float(np.ceil((cy.max() - y0) / cell_m))
    check_fits(where, max(fx, 1.0) * max(fy, 1.0) * BYTES_PER_CELL,
               f"a ground height map of {fx:.3g} x {fy:.3g} cells of {cell_m:g} m", hint="raise the cell size")
    nx = max(int(fx), 1)
    ny = max(int(fy), 1)
    xs = x0 + (np.arange(nx) + 0.5) * cell_m
    ys = y0 + (np.arange(ny) + 0.5) * cell_m
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    top = float(ch.max()) + 1.0
    origins = (plane.origin + X.reshape(-1, 1) * e1 + Y.reshape(-1, 1) * e2 + top * n).astype(np.float32)
    down = np.broadcast_to((-n).astype(np.float32), origins.shape)
    heights = np.full(nx * ny, NO_GROUND)
    ground_ids = np.array([LABELS[k] for k in GROUND_LABELS])
    labelled = bool(np.isin(face_labels, ground_ids).any())
    alive = np.arange(nx * ny)
    o = origins
    for _ in range(MAX_PEEL_LAYERS):
        hits = caster.intersect(o, down[: len(o)])
        hit = hits.hit
        if labelled:
            is_ground = hit & np.isin(face_labels[np.maximum(hits.face, 0)], ground_ids)
        else:
            is_ground = hit & (hits.normal @ n.astype(np.float32) > UPWARD_COS)
        done = is_ground
        heights[alive[done]] = plane.signed_distance(hits.point[done])
        go_on = hit & ~is_ground  # a roof, a deck, a car: continue below it
        if not go_on.any():
            break
        alive = alive[go_on]
        o = spawn_ray(hits.point[go_on], hits.normal[go_on], down[: int(go_on.sum())])
    return HeightMap(plane, x0, y0, float(cell_m), heights.reshape(nx, ny))


def basin_sources(sources_xy: tuple[float, ...] | None, wet_map: HeightMap) -> np.ndarray | None:
    """World (x, y) source points x1,y1,x2,y2,... -> (K, 2) cells of the map; None: the border."""
    if sources_xy is None:
        return None
    xy = np.asarray(sources_xy, np.float64).reshape(-1, 2)
    pts = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    i, j, inside = wet_map.cell_of(wet_map.plane_coords(pts))
    if not inside.all():
        x, y = xy[int(np.flatnonzero(~inside)[0])]
        raise ConfigError(f"flood.sources_xy: ({x:g}, {y:g}) lies outside the scene's ground map")
    return np.stack([i, j], 1)


def basin_wet(wet_map: HeightMap, level_m: float, sources: np.ndarray | None) -> np.ndarray:
    """Where water stands: the cells below `level_m` connected to `sources` (None: the border),
    grown by one cell so that the shoreline comes from the geometry (the depth test against the
    rising ground), not from the map's cell edges. -> (nx, ny) bool."""
    from scipy import ndimage

    return ndimage.binary_dilation(flood_fill(wet_map.heights, level_m, sources=sources))


def water_surface(cfg: "Flood", level_plane: Plane, field: WaveField, bounds: np.ndarray, *,
                  wet: np.ndarray | None = None, wet_map: HeightMap | None = None, has_ground: bool = True,
                  support: SupportWater | None = None) -> WaterSurface:
    """The traced surface: the level plane with its waves and optics, where water stands (basin
    mode: `wet` on `wet_map`), ending at the scene's box seen on the plane (far_field "scene").
    far_field None resolves to "scene" where the scene has ground and to "infinite" where it has
    not (has_ground False: no ground below the cameras, a head on a wall, `ground_plane`'s third
    value): the box is then the subject's, and the cameras ~1 m in front of the fox's wall stood
    outside it, so each view showed the water's edge as a diagonal line in front of the wall, the
    wall under the level dry below it. support: where a table top's surface is (`support_water`);
    None resolves to "support" where it is given: the water stands on the table's cells, not out
    in the air past its edge (nor cut by the box there, seen as a tilted quad from the cameras
    above it). A far_field given is honoured either way ("support" with no table: the box); in
    basin mode the basin's wet cells stand, within the table's rectangle."""
    far = cfg.far_field if cfg.far_field is not None else (
        "support" if support is not None else "scene" if has_ground else "infinite")
    extent, extent_from, outline, outline_convex = None, "the scene's box", None, True
    if far == "support" and support is not None:
        extent, extent_from = support.extent, "the table top (its cells, within this rectangle)"
        if wet is None:
            wet, wet_map, outline, outline_convex = support.wet, support.wet_map, support.outline, support.outline_convex
    elif far in ("scene", "support"):
        extent = plane_extent(level_plane, bounds)
    return WaterSurface(level_plane, field, water_optics(cfg), wet=wet, wet_map=wet_map,
                        wet_outside=cfg.mode == "basin" and cfg.sources_xy is None, extent=extent, extent_from=extent_from,
                        outline=outline, outline_convex=outline_convex)
