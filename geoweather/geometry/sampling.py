"""Area-weighted surface sampling and nested voxel sampling of metaballs (ClimateNeRF supp. §1.2).

`sample_faces` draws stratified, area-weighted points on triangles: every face gets at least one
sample and each sample carries the area it stands for, so small parts (a pole's cap) are never
missed and sums over samples estimate areas without bias.

`nested_voxel_sampling` places the snow's metaballs. N_n nests have radii R_k = R_0 q^k (a
geometric progression) on columns of side s_k = R_k / RADIUS_PER_CELL over the plane
perpendicular to `up` (snow falls from above, so what it lands on is a height field locally).
Within a column, samples split into surface layers at height gaps; a layer becomes one ball of
nest k if it is a patch of surface that this nest can carry: planar, covering a quarter of the
column or more, and not thin, i.e. along each axis at least one neighbouring column holds a layer
at a matching height (an edge of a roof passes, a pole's cap or a ledge narrower than a column
does not). Otherwise, except at the last nest, its faces are resampled at the next nest's
density inside that column. Large balls thus cover flat open ground and the rims of broad
surfaces; thin structures (a pole, a parapet) get small ones (supp. Fig. 2). A ball's amplitude
is its layer's mean weight, so partial shelter thins the snow smoothly.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from ..config import check_fits
from ..jit import numba

njit = numba.njit

RADIUS_PER_CELL = 1.75
"""Metaball radius over column side. On a lattice of spacing s the poly6 layer's ripple is
+-5 % at R = 1.5 s, +-0.6 % at 1.75 s (measured; near a zero of the kernel's Fourier transform
at the lattice frequency), +-1.4 % at 2 s: 1.75 keeps a flat cover even while each point is
reached by ~10 balls."""
SAMPLES_PER_CELL = 6.0
"""Area-weighted samples per s_k^2 of surface at nest k: enough that a full column is rarely
empty (which would only send its neighbours one nest finer, never lose snow)."""
W_MIN = 0.02
"""Samples and layers below this weight receive no snow (walls, ceilings, full shelter)."""
GAP_PER_CELL = 0.4
"""Two samples in one column more than 0.4 s apart in height belong to different layers (a 15 cm
curb splits a 33 cm column; a 35 degree roof, whose samples spread over 0.7 s, does not)."""
AREA_MIN_PER_CELL = 0.25
"""A layer must cover a quarter of its column's s_k^2 (area-weighted sample sum) to be carried."""
PLANAR_TOL_PER_CELL = 0.08
"""A layer is planar when its samples lie within 0.08 s (rms) of their weighted plane."""
MIN_SAMPLES_PER_LAYER = 1
R2_ALPHA = (0.7548776662466927, 0.5698402909980532)  # the R2 sequence (Roberts 2018), 2D
# Column keys pack (i, j) as (i + 2^23) 2^24 + (j + 2^23): exact in int64 for |i|, |j| < 2^23
# columns (80 km at 1 cm columns).
_KEY_OFFSET = 1 << 23
_KEY_BASE = 1 << 24


@dataclass(frozen=True)
class SurfaceSamples:
    """points (N, 3) f32 on the mesh, normals (N, 3) f32 (face normals), face (N,) i64,
    bary (N, 2) f32 (u, v with p = (1-u-v) v0 + u v1 + v v2), area (N,) f32 m^2 each stands for."""

    points: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    area: np.ndarray

    def __len__(self) -> int:
        return len(self.face)

    def take(self, idx) -> "SurfaceSamples":
        return SurfaceSamples(self.points[idx], self.normals[idx], self.face[idx], self.bary[idx], self.area[idx])

    @classmethod
    def concat(cls, parts: list["SurfaceSamples"]) -> "SurfaceSamples":
        if not parts:
            return empty_samples()
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("points", "normals", "face", "bary", "area")))


def empty_samples() -> SurfaceSamples:
    return SurfaceSamples(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), np.zeros(0, np.int64),
                          np.zeros((0, 2), np.float32), np.zeros(0, np.float32))


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 triangle areas."""
    tri = np.asarray(vertices, np.float64)[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


# Bytes one surface sample holds while `sample_faces` builds it (face id, index and offsets in
# int64, the R2 point, barycentrics, point and normal in float64): refused beyond the budget.
BYTES_PER_SAMPLE = 160


def sample_faces(vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray, density_per_m2: float, *,
                 rng: np.random.Generator, face_ids: np.ndarray | None = None, min_per_face: int = 1,
                 where: str = "surface sampling") -> SurfaceSamples:
    """Stratified area-weighted samples on the faces `face_ids` (default all).

    Each face gets n_f = max(min_per_face, stochastic_round(area_f * density)) points from a
    randomly shifted R2 low-discrepancy sequence, mapped to the triangle by the area-preserving
    warp (1 - sqrt(a)) v0 + sqrt(a) (1 - b) v1 + sqrt(a) b v2; each stands for area_f / n_f.
    Zero-area faces get none.
    """
    faces = np.asarray(faces, np.int64)
    ids = np.arange(len(faces)) if face_ids is None else np.asarray(face_ids, np.int64)
    area = face_areas(vertices, faces[ids])
    ids, area = ids[area > 0], area[area > 0]
    if len(ids) == 0:
        return empty_samples()
    expect = area * density_per_m2
    # a scene in large units (a splat or capture taken as metres) can ask for billions of samples
    check_fits(where, (float(expect.sum()) + len(ids) * min_per_face) * BYTES_PER_SAMPLE,
               f"{float(expect.sum()):.3g} surface samples ({float(area.sum()):.3g} m^2 at {density_per_m2:.3g} /m^2)",
               hint="give the scene's scale (metres_per_unit) or a larger size")
    n = np.floor(expect + rng.random(len(ids))).astype(np.int64)
    n = np.maximum(n, min_per_face)
    ids, area, n = ids[n > 0], area[n > 0], n[n > 0]
    if len(ids) == 0:
        return empty_samples()
    fid = np.repeat(ids, n)
    # index of each sample within its face, for the low-discrepancy sequence
    first = np.repeat(np.cumsum(n) - n, n)
    j = np.arange(len(fid)) - first
    shift = np.repeat(rng.random((len(ids), 2)), n, axis=0)
    ab = np.mod(shift + (j[:, None] + 1) * np.asarray(R2_ALPHA), 1.0)
    sa = np.sqrt(ab[:, 0])
    u = sa * (1.0 - ab[:, 1])
    v = sa * ab[:, 1]
    tri = np.asarray(vertices, np.float64)[faces[fid]]
    p = (1.0 - u - v)[:, None] * tri[:, 0] + u[:, None] * tri[:, 1] + v[:, None] * tri[:, 2]
    return SurfaceSamples(p.astype(np.float32), np.asarray(face_normals, np.float32)[fid], fid,
                          np.stack([u, v], 1).astype(np.float32), np.repeat(area / n, n).astype(np.float32))


def cone_directions(axis: np.ndarray, half_angle_rad: float, k: int, phase: np.ndarray) -> np.ndarray:
    """k stratified unit directions in the cone of half-angle around `axis`, per phase.

    Uniform in solid angle: cos(theta_j) = 1 - (j + 1/2) / k (1 - cos alpha), phi_j = j golden
    angle + phase. axis (3,) unit; phase (N,) radians (a random rotation per point).
    -> (N, k, 3) float32. k = 1 is the axis itself.
    """
    axis = np.asarray(axis, np.float64)
    axis = axis / np.linalg.norm(axis)
    n = len(phase)
    if k == 1 or half_angle_rad == 0:
        return np.broadcast_to(axis.astype(np.float32), (n, k, 3)).copy()
    e1, e2, cos_t, sin_t = cone_frame(axis, half_angle_rad, k)
    j = np.arange(k)
    phi = j[None, :] * (np.pi * (3.0 - np.sqrt(5.0))) + np.asarray(phase, np.float64)[:, None]
    d = (cos_t[None, :, None] * axis + (sin_t * np.cos(phi))[..., None] * e1 + (sin_t * np.sin(phi))[..., None] * e2)
    return d.astype(np.float32)


def cone_frame(axis: np.ndarray, half_angle_rad: float, k: int) -> tuple[np.ndarray, ...]:
    """`cone_directions`' frame and strata: e1, e2 (3,) float64 perpendicular to the unit axis,
    and the k stratified cos / sin (k,) of the polar angle."""
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    j = np.arange(k)
    cos_t = 1.0 - (j + 0.5) / k * (1.0 - np.cos(half_angle_rad))
    sin_t = np.sqrt(np.clip(1.0 - cos_t**2, 0, 1))
    return e1, e2, cos_t, sin_t


# --- nested voxel sampling ---------------------------------------------------------------------
@dataclass(frozen=True)
class Metaballs:
    """Snow metaballs. centres (M, 3) f32 (on the surface), normals (M, 3) f32 unit (mean normal of
    the layer), radii (M,) f32, sigmas (M,) f32 (amplitude = mean snow weight of the layer),
    nest (M,) int8 (0 = largest), face (M,) i64 and bary (M, 2) f32 of the centre's sample."""

    centres: np.ndarray
    normals: np.ndarray
    radii: np.ndarray
    sigmas: np.ndarray
    nest: np.ndarray
    face: np.ndarray
    bary: np.ndarray

    def __len__(self) -> int:
        return len(self.radii)


@dataclass
class NestStats:
    """Per nest: samples drawn, samples weighted (rays cast), layers, balls placed, descended."""

    radius_m: list[float] = field(default_factory=list)
    samples: list[int] = field(default_factory=list)
    weighted: list[int] = field(default_factory=list)
    balls: list[int] = field(default_factory=list)
    descended: list[int] = field(default_factory=list)


def nest_radii(largest_radius_m: float, nests: int, ratio: float) -> np.ndarray:
    """R_k = R_0 ratio^k, k = 0..nests-1 (a geometric progression)."""
    return largest_radius_m * ratio ** np.arange(nests, dtype=np.float64)


def _plane_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    helper = np.array([1.0, 0, 0]) if abs(up[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(up, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def nested_voxel_sampling(vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray, *, radii: np.ndarray,
                          up: np.ndarray, weight_fn: Callable[[SurfaceSamples], np.ndarray], rng: np.random.Generator,
                          face_ids: np.ndarray | None = None, keep_fn: Callable[[np.ndarray], np.ndarray] | None = None,
                          samples_per_cell: float = SAMPLES_PER_CELL, roughness_m: float = 0.0,
                          where: str = "surface sampling") -> tuple[Metaballs, NestStats]:
    """Place metaballs on the surfaces of (vertices, faces), nest by nest (module docstring).

    radii: (N_n,) decreasing ball radii; up (3,) unit; weight_fn(samples) -> (N,) snow weight in
    [0, 1] (slope x visibility; only called on samples that keep_fn(points) keeps); face_ids:
    faces to sample (default all). roughness_m: the rms of the surface's own noise, metres: a
    layer is planar when its rms residual is within max(PLANAR_TOL_PER_CELL s, roughness_m), so
    a nest does not refuse a layer for bumps the mesh cannot resolve (0: the plain test).
    Randomness (sample positions, column offsets) from rng.
    """
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    e1, e2 = _plane_basis(up)
    stats = NestStats()
    parts: list[Metaballs] = []
    todo_faces = np.arange(len(faces)) if face_ids is None else np.asarray(face_ids, np.int64)
    region = None  # (column keys, hmin, hmax, side, offset) of the layers that descended
    coarser: list[tuple] = []  # the same for the layers coarser nests accepted
    for k, radius in enumerate(np.asarray(radii, np.float64)):
        s = radius / RADIUS_PER_CELL
        last = k == len(radii) - 1
        smp = sample_faces(vertices, faces, face_normals, samples_per_cell / (s * s), rng=rng, face_ids=todo_faces,
                           where=where)
        stats.radius_m.append(float(radius))
        stats.samples.append(len(smp))
        p = smp.points.astype(np.float64)
        if region is not None and len(smp):
            keys_prev, lo_prev, hi_prev, s_prev, off_prev = region
            ck = _column_keys(p, e1, e2, s_prev, off_prev)
            pos = np.searchsorted(keys_prev, ck)
            pos = np.minimum(pos, len(keys_prev) - 1)
            h = p @ up
            inside = (keys_prev[pos] == ck) & (h >= lo_prev[pos] - 0.5 * s_prev) & (h <= hi_prev[pos] + 0.5 * s_prev)
            smp = smp.take(np.flatnonzero(inside))
        if keep_fn is not None and len(smp):
            smp = smp.take(np.flatnonzero(keep_fn(smp.points)))
        w = np.asarray(weight_fn(smp), np.float64) if len(smp) else np.zeros(0)
        stats.weighted.append(len(smp))
        sel = w >= W_MIN
        smp, w = smp.take(np.flatnonzero(sel)), w[sel]
        if len(smp) == 0:
            stats.balls.append(0)
            stats.descended.append(0)
            break
        offset = rng.random(2) * s
        p = smp.points.astype(np.float64)
        ck = _column_keys(p, e1, e2, s, offset)
        h = p @ up
        order = np.lexsort((h, ck))
        smp, w, ck, h, p = smp.take(order), w[order], ck[order], h[order], p[order]
        layer = _split_layers(ck, h, GAP_PER_CELL * s)
        L = layer[-1] + 1
        a = smp.area.astype(np.float64)
        aw = a * w
        cnt = np.bincount(layer, minlength=L)
        a_sum = np.bincount(layer, a, L)
        w_mean = np.bincount(layer, aw, L) / a_sum
        wt = aw + 1e-12
        wsum = np.bincount(layer, wt, L)
        cen = np.stack([np.bincount(layer, wt * p[:, i], L) for i in range(3)], 1) / wsum[:, None]
        nrm = np.stack([np.bincount(layer, a * smp.normals[:, i], L) for i in range(3)], 1)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        resid = np.einsum("ij,ij->i", p - cen[layer], nrm[layer])
        rms = np.sqrt(np.bincount(layer, wt * resid * resid, L) / wsum)
        first = np.flatnonzero(np.r_[True, layer[1:] != layer[:-1]])
        l_key = ck[first]
        l_lo = h[first]
        l_hi = np.maximum.reduceat(h, first)
        if last:
            accept = np.ones(L, bool)
        else:
            planar = rms <= max(PLANAR_TOL_PER_CELL * s, roughness_m)
            nidx, ncoarse = _neighbours(l_key, l_lo, l_hi, s, offset, coarser)
            nb = (nidx >= 0) | ncoarse
            interior = nb.all(axis=1)
            big = a_sum >= AREA_MIN_PER_CELL * s * s
            accept = planar & big & (nb[:, 0] | nb[:, 1]) & (nb[:, 2] | nb[:, 3]) & (cnt >= MIN_SAMPLES_PER_LAYER)
            # A sliver (a broad surface's rim cut by the column grid) next to a carried layer is
            # carried by that layer's ball, which reaches 1.75 columns: dropped, not refined.
            carried = ncoarse | ((nidx >= 0) & accept[np.maximum(nidx, 0)])
            sliver = ~big & carried.any(axis=1)
        # Where a ball sits: over its column's centre on the layer's fitted plane, so that full
        # columns form a regular lattice (an even layer, as tau_for_depth assumes); edge layers
        # (not interior, at the last nest) on the sample nearest their weighted centroid, which
        # lies on the surface. The sample nearest the centroid also gives face and barycentrics.
        dist = np.linalg.norm(p - cen[layer], axis=1)
        o2 = np.lexsort((dist, layer))
        pick = o2[np.r_[True, layer[o2][1:] != layer[o2][:-1]]]  # one per layer, in layer order
        acc = np.flatnonzero(accept)
        pk = pick[acc]
        centre = p[pk].copy()
        if last:
            nidx, ncoarse = _neighbours(l_key, l_lo, l_hi, s, offset, coarser)
            interior = ((nidx >= 0) | ncoarse).all(axis=1)
            sliver = np.zeros(L, bool)
        lat = np.flatnonzero(interior[acc])
        if len(lat):
            centre[lat] = _column_centre_on_plane(l_key[acc[lat]], cen[acc[lat]], nrm[acc[lat]], e1, e2, up, s, offset)
        parts.append(Metaballs(centre.astype(np.float32), nrm[acc].astype(np.float32), np.full(len(acc), radius, np.float32),
                               w_mean[acc].astype(np.float32), np.full(len(acc), k, np.int8), smp.face[pk], smp.bary[pk]))
        stats.balls.append(len(acc))
        down = np.flatnonzero(~accept & ~sliver)
        stats.descended.append(len(down))
        if last or len(down) == 0:
            break
        # Next nest: resample the faces of the layers that descended, inside their columns only.
        down_samples = np.isin(layer, down)
        todo_faces = np.unique(smp.face[down_samples])
        rk, rlo, rhi = _merge_columns(l_key[down], l_lo[down], l_hi[down])
        region = (rk, rlo, rhi, s, offset)
        # only layers that fill their column vouch for the columns next to them at finer nests
        full = acc[interior[acc]]
        coarser.append((l_key[full], l_lo[full], l_hi[full], s, offset))
    return _concat_balls(parts), stats


def _column_centre_on_plane(keys, cen, nrm, e1, e2, up, s, offset) -> np.ndarray:
    """The point over each column's centre on the plane through cen with normal nrm. (L, 3)."""
    i = keys // _KEY_BASE - _KEY_OFFSET
    j = keys % _KEY_BASE - _KEY_OFFSET
    base = np.outer((i + 0.5) * s + offset[0], e1) + np.outer((j + 0.5) * s + offset[1], e2)
    # (base + t up - cen) . n = 0; accepted layers are far from vertical (n . up >= ~0.5)
    t = np.einsum("ij,ij->i", cen - base, nrm) / np.maximum(nrm @ up, 0.1)
    return base + t[:, None] * up


def _column_keys(p: np.ndarray, e1: np.ndarray, e2: np.ndarray, s: float, offset: np.ndarray) -> np.ndarray:
    """int64 key of the column (side s, grid shifted by offset) holding each point."""
    i = np.floor((p @ e1 - offset[0]) / s).astype(np.int64)
    j = np.floor((p @ e2 - offset[1]) / s).astype(np.int64)
    return (i + _KEY_OFFSET) * _KEY_BASE + (j + _KEY_OFFSET)


def _merge_columns(keys, lo, hi):
    """Sorted unique column keys with the union height range of their layers."""
    order = np.argsort(keys, kind="stable")
    keys, lo, hi = keys[order], lo[order], hi[order]
    first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    return keys[first], np.minimum.reduceat(lo, first), np.maximum.reduceat(hi, first)


@njit(cache=True)
def _split_layers(ck, h, gap):
    """Layer id of each sample (sorted by column, then height): new layer at a column change or
    a height gap larger than `gap`."""
    out = np.zeros(ck.shape[0], np.int64)
    cur = 0
    for i in range(1, ck.shape[0]):
        if ck[i] != ck[i - 1] or h[i] - h[i - 1] > gap:
            cur += 1
        out[i] = cur
    return out


def _neighbours(keys, lo, hi, s, offset, coarser) -> tuple[np.ndarray, np.ndarray]:
    """For each layer's neighbouring column at +i, -i, +j, -j: the index of a layer of this nest
    there whose height range comes within one column side of its own (keys sorted; -1 if none),
    and whether a coarser nest accepted a full layer there instead (`coarser`: list of (keys,
    lo, hi, side, offset) with sorted keys), for columns this nest did not resample.
    -> (idx (L, 4) int64, coarse (L, 4) bool).
    """
    n = len(keys)
    idx = np.full((n, 4), -1, np.int64)
    coarse = np.zeros((n, 4), bool)
    i = keys // _KEY_BASE - _KEY_OFFSET
    j = keys % _KEY_BASE - _KEY_OFFSET
    for q, (di, dj) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
        nk = (i + di + _KEY_OFFSET) * _KEY_BASE + (j + dj + _KEY_OFFSET)
        idx[:, q] = _overlaps(keys, lo, hi, nk, lo, hi, s)
        miss = np.flatnonzero(idx[:, q] < 0)
        if coarser and len(miss):
            # the neighbour column's centre, in plane coordinates
            cx = (i[miss] + di + 0.5) * s + offset[0]
            cy = (j[miss] + dj + 0.5) * s + offset[1]
            for ck, clo, chi, cs, coff in coarser:
                ki = np.floor((cx - coff[0]) / cs).astype(np.int64)
                kj = np.floor((cy - coff[1]) / cs).astype(np.int64)
                ckey = (ki + _KEY_OFFSET) * _KEY_BASE + (kj + _KEY_OFFSET)
                coarse[miss, q] |= _overlaps(ck, clo, chi, ckey, lo[miss], hi[miss], max(s, cs)) >= 0
    return idx, coarse


def _overlaps(keys, lo, hi, qkey, qlo, qhi, slack, max_layers: int = 4) -> np.ndarray:
    """For each query (qkey, [qlo, qhi]): the index of a layer with that key (keys sorted, a
    column's layers contiguous) whose height range comes within `slack`, else -1. -> (Q,) int64."""
    found = np.full(len(qkey), -1, np.int64)
    if len(keys) == 0:
        return found
    pos = np.searchsorted(keys, qkey)
    for m in range(max_layers - 1, -1, -1):  # lowest matching offset wins
        k = np.minimum(pos + m, len(keys) - 1)
        ok = (keys[k] == qkey) & (lo[k] <= qhi + slack) & (hi[k] >= qlo - slack) & (pos + m < len(keys))
        found[ok] = k[ok]
    return found


def _concat_balls(parts: list[Metaballs]) -> Metaballs:
    if not parts:
        return Metaballs(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), np.zeros(0, np.float32),
                         np.zeros(0, np.float32), np.zeros(0, np.int8), np.zeros(0, np.int64), np.zeros((0, 2), np.float32))
    return Metaballs(*(np.concatenate([getattr(p, k) for p in parts]) for k in
                       ("centres", "normals", "radii", "sigmas", "nest", "face", "bary")))
