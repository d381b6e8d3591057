"""Wet surfaces: the darkening and gloss of a water film, and puddles in the ground's low spots.

A water film darkens what it covers (light scattered by the surface is partly trapped by total
internal reflection in the film, Lekner & Dorf 1988) and adds a Fresnel-weighted mirror
reflection; puddles fill the ground's depressions (morphological reconstruction of a ground
height grid) and reflect like flat water.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

from ...jit import numba
import numpy as np

from ...contracts import RayQueries
from ...conventions import GROUND_LABELS, LABELS
from ...physics.optics import schlick_fresnel
from ...rays import spawn_ray
from ...config import check_fits
from .shelter import MAP_BYTES_PER_CELL, dot3, plane_basis


PUDDLE_CELL_M = 0.2
"""Ground-height grid for puddles; puddles are metres across, so 20 cm resolves them."""
PUDDLE_MIN_DEPTH_M = 0.005
"""Water shallower than 5 mm wets the ground but does not pool into a mirror."""
WATER_IOR = 1.333
WATER_F0 = ((WATER_IOR - 1) / (WATER_IOR + 1)) ** 2  # Fresnel at normal incidence, ~0.02
WET_FILM_GLOSS = 0.35
"""A wet street's film is rough: its mirror lobe carries about a third of a puddle's (a single
mirror ray stands in for the blurred lobe; the flood's sigma-point lobe is the full version)."""
MIN_GLOSS = 0.01
"""Reflections weighted below 1% are not traced (at most 1% of a pixel's radiance; most of the
near street at steep view angles, where Fresnel is ~2-5%, falls below it)."""
WET_MIN_UP = 0.5
"""Surfaces whose normal is within 60 degrees of up hold a water film (steeper ones drain)."""


# --- puddles: depressions of the ground -----------------------------------------------------
def depression_depth(height: np.ndarray) -> np.ndarray:
    """Depth (ny, nx) to which water would fill each cell's depression before spilling over.

    height: (ny, nx) ground heights; inf (or NaN) where no ground was found, which drains like
    the grid's border (a hole in the mesh is not a wall that would pond everything around it).
    The filled surface is the morphological reconstruction by erosion of the heights from the
    outlets (Soille 2004, §6.3.4): water leaves the grid at its edges and at holes.
    """
    from skimage.morphology import reconstruction

    h = np.asarray(height, dtype=np.float64)
    finite = np.isfinite(h)
    if h.ndim != 2 or not finite.any():
        return np.zeros(h.shape)
    hh = np.where(finite, h, h[finite].min())
    outlet = ~finite
    outlet[0, :] = outlet[-1, :] = outlet[:, 0] = outlet[:, -1] = True
    seed = np.where(outlet, hh, hh.max())
    filled = reconstruction(seed, hh, method="erosion")
    return np.where(finite, filled - hh, 0.0)


@dataclass(frozen=True)
class PuddleMap:
    """Water depth (ny, nx) float32 metres over the ground, cells of `cell_m` from `origin`."""

    depth: np.ndarray
    origin: np.ndarray
    cell_m: float
    e1: np.ndarray
    e2: np.ndarray

    def depth_at(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points).reshape(-1, 3)
        i = np.floor((dot3(p, self.e2) - self.origin[1]) / self.cell_m).astype(np.int64)
        j = np.floor((dot3(p, self.e1) - self.origin[0]) / self.cell_m).astype(np.int64)
        ny, nx = self.depth.shape
        on = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
        out = np.zeros(len(p), np.float32)
        out[on] = self.depth[i[on], j[on]]
        return out


def build_puddle_map(caster, face_labels: np.ndarray, bounds: np.ndarray, *, up: np.ndarray, fill: float,
                     cell_m: float = PUDDLE_CELL_M) -> PuddleMap:
    """Ground heights from rays cast straight down (through roofs, cars and trees to the first
    ground-labelled surface), their depressions, filled to `fill` in [0, 1] of their depth."""
    up = np.asarray(up, dtype=np.float64)
    e1, e2 = plane_basis(up)
    corners = np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]], np.float64)
    uv = np.stack([corners @ e1, corners @ e2], 1)
    lo = uv.min(0)
    nf = np.maximum(np.ceil((uv.max(0) - lo) / cell_m), 1)
    check_fits("rain.puddles", float(nf[0]) * float(nf[1]) * MAP_BYTES_PER_CELL,
               f"the puddle map of the scene ({nf[0]:.3g} x {nf[1]:.3g} cells of {cell_m:g} m)",
               hint="crop the mesh, or set puddles = 0")
    n = nf.astype(int)
    jj, ii = np.meshgrid(np.arange(n[0]), np.arange(n[1]))
    cu = lo[0] + (jj.ravel() + 0.5) * cell_m
    cv = lo[1] + (ii.ravel() + 0.5) * cell_m
    top = float((corners @ up).max()) + 1.0
    origins = (cu[:, None] * e1 + cv[:, None] * e2 + top * up).astype(np.float32)
    down = np.broadcast_to((-up).astype(np.float32), origins.shape)
    ground_ids = np.array([LABELS[k] for k in GROUND_LABELS])
    height = np.full(len(origins), np.inf)
    todo = np.arange(len(origins))
    o = origins
    for _ in range(8):  # pass through at most 8 layers of non-ground (roof, canopy, car) per cell
        if len(todo) == 0:
            break
        hits = caster.intersect(o, down[: len(todo)])
        hit = hits.hit
        lab = np.where(hit, face_labels[np.where(hit, hits.face, 0)], -1)
        is_ground = hit & np.isin(lab, ground_ids)
        height[todo[is_ground]] = dot3(hits.point[is_ground], up)
        again = hit & ~is_ground
        o = spawn_ray(hits.point[again], hits.normal[again], down[: int(again.sum())])
        todo = todo[again]
    depth = depression_depth(height.reshape(n[1], n[0])) * float(fill)
    return PuddleMap(depth.astype(np.float32), lo, float(cell_m), e1, e2)


# --- optics of a wet surface ------------------------------------------------------------------
def water_schlick(cos_theta: np.ndarray) -> np.ndarray:
    """Schlick reflectance of a water film (`physics.optics.schlick_fresnel` at water's f0)."""
    return schlick_fresnel(cos_theta, WATER_F0)


# Hemispherically averaged Fresnel reflectance of a water surface, for diffuse light from
# outside (r_e ~ 0.066) and from inside (r_i = 1 - (1 - r_e) / n^2 ~ 0.47: most of what the
# wet surface scatters back up is totally internally reflected), Lekner & Dorf (1988).
_R_EXT = 0.066
_R_INT = 1.0 - (1.0 - _R_EXT) / WATER_IOR**2


def wet_albedo_ratio(albedo: np.ndarray) -> np.ndarray:
    """a_wet / a for a surface of albedo a under a water film (Lekner & Dorf 1988):
    a_wet = (1 - r_e) a (1 - r_i) / (1 - a r_i), summing the film's internal bounces.
    Dark surfaces darken most (a = 0.1: x0.51; a = 0.8: x0.79). albedo: (N, 3) -> (N, 3)."""
    a = np.clip(np.asarray(albedo, dtype=np.float32), 0.0, 1.0)
    return np.float32((1.0 - _R_EXT) * (1.0 - _R_INT)) / (np.float32(1.0) - a * np.float32(_R_INT))


@numba.njit(parallel=True, cache=True)
def _darken_kernel(rgb, sel, wet, albedo, k_num, r_int, out):
    one, zero = np.float32(1.0), np.float32(0.0)
    for k in numba.prange(sel.shape[0]):
        i = sel[k]
        w = wet[i]
        for c in range(3):
            a = min(max(albedo[k, c], zero), one)
            out[i, c] = rgb[i, c] * (one - w + w * (k_num / (one - a * r_int)))


def wet_darkened(rgb: np.ndarray, sel: np.ndarray, wet: np.ndarray, albedo: np.ndarray) -> np.ndarray:
    """rgb (N, 3) float32 with rows sel (K,) darkened by their film: rgb (1 - w + w a_wet / a),
    w = wet[sel], a = albedo (K, 3) (`wet_albedo_ratio`); one pass, in float32 as its numpy
    form `rgb[sel] * (1 - w + w * wet_albedo_ratio(albedo))`. -> a new (N, 3) array."""
    out = np.array(rgb, dtype=np.float32, copy=True)
    _darken_kernel(np.ascontiguousarray(rgb, np.float32), np.ascontiguousarray(sel, np.int64),
                   np.ascontiguousarray(wet, np.float32), np.ascontiguousarray(albedo, np.float32),
                   np.float32((1.0 - _R_EXT) * (1.0 - _R_INT)), np.float32(_R_INT), out)
    return out


# --- where and how wet: per-ray weights -------------------------------------------------------
@dataclass(frozen=True)
class WetWeights:
    """Per ray: wet (N,) float32 in [0, 1], how much of the surface's colour is the wet one;
    gloss (N,) float32, the weight of its mirror reflection (0: no reflection ray);
    mirror_normal (N, 3) float32, what it mirrors about (up on a puddle, else the surface)."""

    wet: np.ndarray
    gloss: np.ndarray
    mirror_normal: np.ndarray
    puddle: np.ndarray
    """(N,) bool: the hit is in a puddle (a flat mirror; the rest are rough films)."""


NOT_WETTED = ("sky", "water", "snow")
"""Classes a film never forms on: open water is the flood's, snow cover is not a wet street."""


def _label_luts() -> tuple[np.ndarray, np.ndarray]:
    """(256,) bool lookups by class id: wettable classes, and ground classes (puddles)."""
    wettable = np.ones(256, np.bool_)
    wettable[[LABELS[k] for k in NOT_WETTED]] = False
    ground = np.zeros(256, np.bool_)
    ground[[LABELS[k] for k in GROUND_LABELS]] = True
    return wettable, ground


# --- the wet kernel's structured arguments (namedtuples of arrays and scalars, which numba reads
# as tuples: unpacked on entry, the loop compiles as with separate arguments) --------------------
WetHits = namedtuple("WetHits", "normals dirs points hit labels")
"""The rays' hits: normals, dirs, points (N, 3) float32, hit (N,) bool, labels (N,) uint8."""
WetRules = namedtuple("WetRules", "wettable ground up wetness film_gloss min_gloss min_up f0")
"""What may hold water and how it mirrors: wettable, ground (256,) bool by class (`_label_luts`),
up (3,) float64, and the scalars `wetness`, `WET_FILM_GLOSS`, `MIN_GLOSS`, `WET_MIN_UP`, `WATER_F0`."""
FallGrid = namedtuple("FallGrid", "dist origin cell top fall_dir e1 e2 tol")
"""`shelter.FallMap` as arrays (dist (0, 0): no shelter map, every film is exposed) and the
shelter tolerance `SHELTER_TOL_M`."""
PuddleGrid = namedtuple("PuddleGrid", "depth origin cell e1 e2 min_depth")
"""`PuddleMap` as arrays (depth (0, 0): no puddles) and `PUDDLE_MIN_DEPTH_M`."""


@numba.njit(parallel=True, cache=True)
def _wet_kernel(hits, rules, fall, pud):
    """Per ray (`WetHits`): wet, gloss, mirror normal, puddle (`WetWeights`'s fields) under
    `WetRules`, the rain's `FallGrid` and the `PuddleGrid`."""
    normals, dirs, points, hit, labels = hits
    wettable, ground, up, wetness, film_gloss, min_gloss, min_up, f0 = rules
    fm_dist, fm_origin, fm_cell, fm_top, fm_dir, fm_e1, fm_e2, fm_tol = fall
    pm_depth, pm_origin, pm_cell, pm_e1, pm_e2, pm_min_depth = pud
    n = dirs.shape[0]
    wet = np.zeros(n, np.float32)
    gloss = np.zeros(n, np.float32)
    mirror = np.zeros((n, 3), np.float32)
    puddle = np.zeros(n, np.bool_)
    fd_up = fm_dir[0] * up[0] + fm_dir[1] * up[1] + fm_dir[2] * up[2]
    fd_e1 = fm_dir[0] * fm_e1[0] + fm_dir[1] * fm_e1[1] + fm_dir[2] * fm_e1[2]
    fd_e2 = fm_dir[0] * fm_e2[0] + fm_dir[1] * fm_e2[1] + fm_dir[2] * fm_e2[2]
    for k in numba.prange(n):
        if not hit[k] or not wettable[labels[k]]:
            continue
        dx, dy, dz = dirs[k, 0] * 1.0, dirs[k, 1] * 1.0, dirs[k, 2] * 1.0
        nx, ny, nz = normals[k, 0] * 1.0, normals[k, 1] * 1.0, normals[k, 2] * 1.0
        if nx * dx + ny * dy + nz * dz > 0:
            nx, ny, nz = -nx, -ny, -nz
        n_up = nx * up[0] + ny * up[1] + nz * up[2]
        if not n_up > min_up:
            continue
        px, py, pz = points[k, 0] * 1.0, points[k, 1] * 1.0, points[k, 2] * 1.0
        film = 0.0
        exposed = True
        if fm_dist.shape[0] > 0:  # FallMap.sheltered
            s = (fm_top - (px * up[0] + py * up[1] + pz * up[2])) / -fd_up
            qu = px * fm_e1[0] + py * fm_e1[1] + pz * fm_e1[2] - s * fd_e1
            qv = px * fm_e2[0] + py * fm_e2[1] + pz * fm_e2[2] - s * fd_e2
            i = int(math.floor((qv - fm_origin[1]) / fm_cell))
            j = int(math.floor((qu - fm_origin[0]) / fm_cell))
            if 0 <= i < fm_dist.shape[0] and 0 <= j < fm_dist.shape[1]:
                exposed = not (s > fm_dist[i, j] + fm_tol)
        if exposed:
            film = wetness * min(max((n_up - min_up) / 0.2, 0.0), 1.0)
        pool = 0.0
        if pm_depth.shape[0] > 0 and ground[labels[k]]:  # PuddleMap.depth_at
            i = int(math.floor((px * pm_e2[0] + py * pm_e2[1] + pz * pm_e2[2] - pm_origin[1]) / pm_cell))
            j = int(math.floor((px * pm_e1[0] + py * pm_e1[1] + pz * pm_e1[2] - pm_origin[0]) / pm_cell))
            if 0 <= i < pm_depth.shape[0] and 0 <= j < pm_depth.shape[1]:
                pool = min(max(pm_depth[i, j] / pm_min_depth - 1.0, 0.0), 1.0)
        w = max(film, pool)
        if pool > 0:
            nx, ny, nz = up[0], up[1], up[2]
            puddle[k] = True
        mirror[k, 0], mirror[k, 1], mirror[k, 2] = nx, ny, nz
        wet[k] = w
        if w <= 0:
            continue
        cos_i = -(dx * nx + dy * ny + dz * nz)
        r_up = (dx + 2.0 * cos_i * nx) * up[0] + (dy + 2.0 * cos_i * ny) * up[1] + (dz + 2.0 * cos_i * nz) * up[2]
        c = min(max(cos_i, 0.0), 1.0)
        g = max(film * film_gloss, pool) * (f0 + (1.0 - f0) * (1.0 - c) ** 5)
        if dx * up[0] + dy * up[1] + dz * up[2] < 0 and r_up > 1e-3 and g > min_gloss:
            gloss[k] = g
    return wet, gloss, mirror, puddle


def wet_weights(normals: np.ndarray, dirs: np.ndarray, points: np.ndarray, hit: np.ndarray, labels: np.ndarray,
                *, up: np.ndarray, wetness: float, fall_map=None, puddle_map: PuddleMap | None = None) -> WetWeights:
    """How wet each hit is and how much it mirrors (numba, one pass; `_reference.wet_weights_reference`
    defines it). Upward-facing hits the rain reaches (`fall_map`) get a film of `wetness`;
    ground in a `puddle_map` depression gets a puddle."""
    from .shelter import SHELTER_TOL_M

    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)
    none2 = np.zeros((0, 0), np.float32)
    v0 = np.zeros(3)
    fm = fall_map
    pm = puddle_map
    hits = WetHits(f32(normals), f32(dirs), f32(points), np.ascontiguousarray(hit, dtype=np.bool_),
                   np.ascontiguousarray(labels, dtype=np.uint8))
    rules = WetRules(*_label_luts(), f64(up), float(wetness), WET_FILM_GLOSS, MIN_GLOSS, WET_MIN_UP, WATER_F0)
    if fm is None:
        fall = FallGrid(none2, np.zeros(2), 1.0, 0.0, v0, v0, v0, SHELTER_TOL_M)
    else:
        fall = FallGrid(f32(fm.dist), f64(fm.origin), float(fm.cell_m), float(fm.top), f64(fm.fall_dir), f64(fm.e1),
                        f64(fm.e2), SHELTER_TOL_M)
    if pm is None:
        puddles = PuddleGrid(none2, np.zeros(2), 1.0, v0, v0, PUDDLE_MIN_DEPTH_M)
    else:
        puddles = PuddleGrid(f32(pm.depth), f64(pm.origin), float(pm.cell_m), f64(pm.e1), f64(pm.e2), PUDDLE_MIN_DEPTH_M)
    w, g, m, pud = _wet_kernel(hits, rules, fall, puddles)
    return WetWeights(w, g, m, pud)


# --- sharing reflection rays between neighbouring pixels ---------------------------------------
SHARE_DEPTH_REL = 0.05
"""Neighbours share a reflection ray only on the same surface: depths within 5%..."""
SHARE_NORMAL_COS = 0.999
"""...and normals within ~2.5 degrees."""


@numba.njit(parallel=True, cache=True)
def _share_kernel(glossy, gloss, puddle, labels, depth, normals, w, block, rel, cos_min, source):
    """source[j]: the corner pixel of glossy[j]'s block when both lie on one film, else itself
    (float32 tests, as numpy evaluates `_reference.shared_reflections_reference`'s)."""
    for j in numba.prange(len(glossy)):
        i = glossy[j]
        y = i // w
        x = i - y * w
        rep = (y - y % block) * w + (x - x % block)
        same = False
        if gloss[rep] > 0 and not puddle[i] and not puddle[rep] and labels[i] == labels[rep]:
            d0 = depth[i]
            if abs(d0 - depth[rep]) <= rel * d0:
                dot = normals[i, 0] * normals[rep, 0] + normals[i, 1] * normals[rep, 1] + normals[i, 2] * normals[rep, 2]
                same = dot > cos_min
        source[j] = rep if same else i


def shared_reflections(gloss: np.ndarray, puddle: np.ndarray, labels: np.ndarray, depth: np.ndarray,
                       normals: np.ndarray, *, h: int, w: int, block: int) -> tuple[np.ndarray, np.ndarray]:
    """Which pixels trace a reflection ray, and whose ray each glossy pixel uses.

    A rough film blurs its reflection over more than a pixel anyway, so within each block x
    block group of pixels a film pixel on the same surface as the group's corner pixel reuses
    the corner's ray (a box blur of the reflection at 1/block^2 of the rays). Puddles (sharp
    mirrors), surface changes and glossy pixels whose corner is not glossy trace their own.
    block = 1 is the reference: every glossy pixel traces. All inputs flat (h * w,): gloss
    float32, puddle bool, labels uint8, depth float32, normals (h * w, 3) float32. One parallel
    pass (`_reference.shared_reflections_reference` is its numpy definition, test_wet).
    -> glossy (M,) pixel ids with gloss > 0, source (M,) the pixel id whose ray each one uses.
    """
    glossy = np.flatnonzero(gloss > 0)
    if block <= 1 or len(glossy) == 0:
        return glossy, glossy
    source = np.empty_like(glossy)
    _share_kernel(glossy, np.ascontiguousarray(gloss, np.float32), np.ascontiguousarray(puddle, np.bool_),
                  np.ascontiguousarray(labels), np.ascontiguousarray(depth, np.float32),
                  np.ascontiguousarray(normals, np.float32), int(w), int(block), np.float32(SHARE_DEPTH_REL),
                  np.float32(SHARE_NORMAL_COS), source)
    return glossy, source


def trace_reflections(tracer: RayQueries, dirs: np.ndarray, points: np.ndarray, ww: WetWeights, source: np.ndarray) -> np.ndarray:
    """Radiance (M, 3) arriving along the mirror reflection at each `source` pixel, each
    distinct source traced once. dirs, points: (N, 3) of all pixels."""
    # the distinct sources, ascending, and each glossy pixel's index among them: np.unique by a
    # mark over the frame's pixels (no sort; source ids are pixel ids < len(dirs))
    mark = np.zeros(len(dirs), np.bool_)
    mark[source] = True
    trace = np.flatnonzero(mark)
    inverse = (np.cumsum(mark) - 1)[source]
    d = dirs[trace]
    nn = ww.mirror_normal[trace]
    r = (d + 2.0 * (-np.einsum("ij,ij->i", d, nn))[:, None] * nn).astype(np.float32)
    refl, _ = tracer.radiance(spawn_ray(points[trace], nn, r), r)
    return refl[inverse.reshape(-1)]
