"""The flood room's numpy twins: each fused kernel's plain definition, which the tests compare
it with (gsplat's `_torch_impl` habit). Nothing in the render path calls these.

| twin | the fast path it defines |
|---|---|
| `cross` | `WaterSurface.cross` (`_water_kernels.water_crossings`) |
| `surface_optics` | `water.surface_optics` (`surface_from_above`, `lobe_side_points`) |
| `screen_lookup` | `water._screen_lookup` (`_water_kernels.screen_lookup`) |
| `interleave_sources`, `interleave_window_sources`, `interleave_fill_missing`, `interleave_combine` | `water._interleave_sources`, `water._interleave_fill_missing`, `water._interleave_combine` |
| `aa_scores` | `water_aa.aa_scores` (`_water_kernels.aa_scores`) |
| `rippled_normals` | `water.rippled_normals` (`_water_kernels.rippled_normals`) |
| `coarse_fill` | `water.coarse_fill` (`_water_kernels.coarse_fill`) |
"""
from __future__ import annotations

import numpy as np

from ...contracts import HitsView as Hits
from ...physics import optics, waves
from .water import (MAX_FOOTPRINT_STRETCH, REUSE_FOOTPRINTS, REUSE_MIN_NORMAL_COS, CoarseSecondary, Interleave, ScreenCache,
                    WaterCrossings, WaterSurface, _reflectance, water_candidates)
from .water_aa import LUMINANCE, NORMAL_GAIN


def cross(surface: WaterSurface, origins: np.ndarray, dirs: np.ndarray, hit_t: np.ndarray, t: float) -> WaterCrossings:
    """Plain reference of `WaterSurface.cross`: `water_candidates`, then `to_plane`, `waves.intersect_numpy`
    and `waves.normals_from_gradient` on the candidates."""
    n = len(dirs)
    ob = np.broadcast_to(np.asarray(origins, np.float32).reshape(-1, 3), (n, 3))
    cand = water_candidates(surface, ob, dirs, hit_t)
    out = WaterCrossings(cand, np.full(n, np.inf), np.ones(n, bool), np.zeros(n, bool),
                         np.zeros((n, 3), np.float32), np.array(ob, np.float32))
    idx = np.flatnonzero(cand)
    if len(idx) == 0:
        return out
    oxy, oh, dxy, dh = surface.to_plane(ob[idx], dirs[idx])
    s, above = waves.intersect_numpy(surface.field, oxy, oh, dxy, dh, t)
    e1, e2, nrm = surface.frame
    grad = waves.height_and_gradient(surface.field, oxy + np.where(np.isfinite(s), s, 0.0)[:, None] * dxy, t)[1]
    meets = s < np.asarray(hit_t, np.float64)[idx]
    out.s[idx], out.in_air[idx], out.meets[idx] = s, above, meets
    out.normal[idx] = np.where(np.isfinite(s)[:, None], waves.normals_from_gradient(grad, e1, e2, nrm), 0.0)
    out.point[idx] = ob[idx] + dirs[idx] * np.where(meets, s, 0.0)[:, None].astype(np.float32)
    return out


def surface_optics(surface: WaterSurface, dirs: np.ndarray, normals: np.ndarray, parity: np.ndarray,
                   rule: optics.LobeRule | None = None):
    """Per surface point seen from the air: Fresnel R (M,), the mirror direction folded above the
    water (M, 3), the side points of group `parity` of the lobe rule (None: the surface's)
    (M, P, 3) and the refracted direction (M, 3). The plain reference of `water.surface_optics`
    (the fused kernels)."""
    opt = surface.optics
    rule = opt.rule if rule is None else rule
    up = surface.level_plane.normal
    # A ray meeting the back of a wave facet (possible only at grazing incidence, where the
    # surface folds over relative to the ray) is treated as grazing: cos_i = 0, R = 1.
    cos_i = np.maximum(-np.einsum("ij,ij->i", dirs, normals), 0.0)
    R = _reflectance(opt, cos_i)
    mirror = optics.fold_above(optics.reflect(dirs, normals), up)
    t1, t2 = optics.lobe_frame(mirror, up)
    c = rule.side[np.asarray(parity, np.int64)]  # (M, P, 3) lobe-frame coefficients
    side = optics.fold_above((c[..., 0:1] * mirror[:, None] + c[..., 1:2] * t1[:, None]
                              + c[..., 2:3] * t2[:, None]).astype(np.float32), up)
    td, _ = optics.refract(dirs, normals, opt.ior)
    return R, mirror, side, td


def screen_lookup(screen: ScreenCache, h: Hits) -> tuple[np.ndarray, np.ndarray]:
    """Plain numpy reference of `water._screen_lookup` (pixel index 0 where not ok, outside the frame)."""
    cam = screen.camera
    # Project into the camera (pinhole, OpenCV axes), in float32: camera-space x, y, z.
    view = h.point - cam.origin.astype(np.float32)
    pc = np.einsum("ij,jk->ik", view, cam.c2w[:3, :3].astype(np.float32))
    z = pc[:, 2]
    zs = np.where(z > 0, z, 1.0)
    col = np.floor(cam.fx * pc[:, 0] / zs + cam.cx)
    row = np.floor(cam.fy * pc[:, 1] / zs + cam.cy)
    inside = h.hit & (z > 0) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    pix = np.where(inside, row * cam.width + col, 0).astype(np.int64)
    dist = np.sqrt(np.einsum("ij,ij->i", view, view))
    cos = np.abs(np.einsum("ij,ij->i", view, h.normal)) / np.maximum(dist, 1e-9)
    footprint = z / cam.fx * np.minimum(1.0 / np.maximum(cos, 1e-9), MAX_FOOTPRINT_STRETCH)
    gv = screen.points[pix] - h.point
    gap = np.sqrt(np.einsum("ij,ij->i", gv, gv))
    same_side = np.abs(np.einsum("ij,ij->i", screen.normals[pix], h.normal)) >= REUSE_MIN_NORMAL_COS
    ok = inside & screen.hit[pix] & (gap <= REUSE_FOOTPRINTS * footprint) & same_side
    return ok, np.where(inside, pix, 0)


def interleave_sources(interleave: Interleave) -> np.ndarray:
    """Plain numpy reference of `water._interleave_sources`."""
    blk = np.asarray(interleave.block, np.int64)
    g = interleave.groups
    if len(blk) == 0:
        return np.empty((0, g), np.int64)
    blk = blk - blk.min()  # block ids are dense (pixel // B lattices): index a table directly
    table = np.full((blk.max() + 1, g), -1, np.int64)
    table[blk, np.asarray(interleave.parity, np.int64)] = np.arange(len(blk))
    return table[blk]


def interleave_window_sources(interleave: Interleave) -> np.ndarray:
    """Plain numpy reference of `water._interleave_sources` for an image interleave (sliding
    windows, `_water_kernels.interleave_window_sources`), by its definition."""
    b, h, w = interleave.block_size, interleave.height, interleave.width
    pix = np.asarray(interleave.pixel, np.int64)
    table = np.full(h * w, -1, np.int64)
    table[pix] = np.arange(len(pix))
    r, c = np.divmod(pix, w)
    src = np.full((len(pix), b * b), -1, np.int64)
    wrap = lambda d: np.where(d > b // 2, d - b, d)  # noqa: E731 - offsets -(b - 1) // 2 .. b // 2
    other = lambda d: np.where(d > 0, d - b, d + b)  # noqa: E731 - the same parity b pixels the other way
    for qr in range(b):
        dr = wrap((qr - r) % b)
        for qc in range(b):
            dc = wrap((qc - c) % b)
            for a, e in ((dr, dc), (other(dr), dc), (dr, other(dc)), (other(dr), other(dc))):
                rr, cc = r + a, c + e
                inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
                cand = np.where(inside, table[np.clip(rr, 0, h - 1) * w + np.clip(cc, 0, w - 1)], -1)
                col = src[:, qr * b + qc]
                src[:, qr * b + qc] = np.where(col < 0, cand, col)
    return src


def interleave_fill_missing(interleave: Interleave, src: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain reference of `water._interleave_fill_missing`, by its definition: block by block
    (in order of each block's first ray), the groups some member has no source for, the k-th of
    them traced by member k mod n (members in ray order) for the members lacking it. -> (rows,
    groups, the edited copy of src)."""
    src = np.array(src, np.int64, copy=True)
    blk = np.asarray(interleave.block, np.int64)
    rows, groups = [], []
    _, first = np.unique(blk, return_index=True)
    for b in blk[np.sort(first)]:
        members = np.flatnonzero(blk == b)
        lacking = (src[members] < 0).any(axis=0)
        for k, q in enumerate(np.flatnonzero(lacking)):
            sel = members[src[members, q] < 0]
            src[sel, q] = -1 - len(rows)
            rows.append(members[k % len(members)])
            groups.append(q)
    return np.asarray(rows, np.int64), np.asarray(groups, np.int64), src


def interleave_combine(centre, own, src, missing, rule: optics.LobeRule) -> np.ndarray:
    """Plain numpy reference of `water._interleave_combine`."""
    m, p = len(centre), rule.per_parity
    acc = np.zeros((m, 3), np.float32)
    for q in range(src.shape[1]):  # in the kernel's order: group by group, point by point, float32 sums
        s = np.asarray(src[:, q], np.int64)  # int64 whatever the fast path's table: the ids times m stay exact
        for j in range(p):
            mine = own[j * m + np.maximum(s, 0)]
            other = missing[np.maximum(-1 - s, 0) * p + j] if len(missing) else 0.0
            acc = acc + np.where((s >= 0)[:, None], mine, other).astype(np.float32)
    return (rule.w0 * centre.astype(np.float64) + rule.w1 * acc.astype(np.float64)).astype(np.float32)


def _neighbour_max_abs_diff(x: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """max over the 4 neighbours of |x - x_nb| for (h, w) or (h, w, c) (max over c); with
    `valid` (h, w) bool, only pairs of two valid pixels count. A NaN step (a NaN value on
    either side) counts as none (np.fmax)."""
    out = np.zeros(x.shape[:2], np.float32)
    for axis in (0, 1):
        diff = np.abs(np.diff(x, axis=axis))
        if diff.ndim == 3:
            diff = np.fmax.reduce(diff, axis=2) if diff.shape[2] else np.zeros(diff.shape[:2], diff.dtype)
        if valid is not None:
            both = valid[1:] & valid[:-1] if axis == 0 else valid[:, 1:] & valid[:, :-1]
            diff = np.where(both, diff, 0.0)
        if axis == 0:
            out[1:] = np.fmax(out[1:], diff)
            out[:-1] = np.fmax(out[:-1], diff)
        else:
            out[:, 1:] = np.fmax(out[:, 1:], diff)
            out[:, :-1] = np.fmax(out[:, :-1], diff)
    return out


def dilate4(mask: np.ndarray) -> np.ndarray:
    """A (h, w) bool mask grown by one pixel in the 4 directions."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def aa_scores(rgb: np.ndarray, water: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """`water_aa.aa_scores` by its definition: the need for more samples per pixel. rgb (h, w, 3) linear; water (h, w) bool (light passed
    through water); normals (h, w, 3) surface normals (0 off the surface; compared only between
    two surface pixels). -> (h, w) float32, 0 away from water."""
    lum = np.clip(rgb, 0.0, 1.0) @ LUMINANCE
    score = _neighbour_max_abs_diff(lum)
    on_surface = np.any(normals != 0, axis=2)
    score = np.fmax(score, NORMAL_GAIN * _neighbour_max_abs_diff(normals, on_surface))
    return np.where(dilate4(water), score, 0.0).astype(np.float32)


def rippled_normals(normals: np.ndarray, grad: np.ndarray | None) -> np.ndarray:
    """Plain numpy reference of `water.rippled_normals`: normalize(n - grad) in float64 where
    grad is not zero, the normal as it is (bit for bit) where it is."""
    if grad is None:
        return normals
    g = np.asarray(grad, np.float64)
    rows = np.flatnonzero(g.any(axis=1))  # no ring there (or finer than the pixel): as is, bit for bit
    out = np.array(normals, np.float32, copy=True)
    n = out[rows].astype(np.float64) - g[rows]
    out[rows] = n / np.linalg.norm(n, axis=1, keepdims=True)
    return out


def coarse_fill(pix: np.ndarray, coarse: np.ndarray, lit_c: np.ndarray, normals: np.ndarray,
                grid: CoarseSecondary, faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which of M water rays at pixels pix (M,) (row-major ids of grid's frame) that are not on
    the coarse grid (coarse (M,) bool) may take the bilinear mix of their grid neighbours'
    radiance lit_c (C, 3) (the coarse rays', in their order), and that mix: every neighbour it
    mixes is water, its radiance finite and <= 1 (above, the display encoding clips and the
    tolerance cannot see a difference), their display radiance within the tolerance, their
    wave normals (normals (M, 3)) near its own and, given faces (M,) (the face each ray's
    mirror ray hit, -1 sky), their face its own. -> (filled (M,) bool, rgb (M, 3) float32: the
    mix where filled, else 0). The definition of `water.coarse_fill`."""
    from ...conventions import linear_to_srgb

    m = len(pix)
    s, h, w = int(grid.scale), int(grid.height), int(grid.width)
    rgb = np.zeros((m, 3), np.float32)
    filled = np.zeros(m, bool)
    fine = np.flatnonzero(~coarse)
    if not len(fine) or not coarse.any():
        return filled, rgb
    ci = np.flatnonzero(coarse)
    row_of = np.full(h * w, -1, np.int64)
    row_of[pix[ci]] = np.arange(len(ci))
    disp = linear_to_srgb(lit_c)
    r, c = np.divmod(pix[fine], w)
    fy, fx = (r % s) / s, (c % s) / s
    r0, c0 = r - r % s, c - c % s
    ok = np.ones(len(fine), bool)
    acc = np.zeros((len(fine), 3), np.float64)
    lo = np.full((len(fine), 3), np.inf, np.float32)
    hi = np.full((len(fine), 3), -np.inf, np.float32)
    nf = normals[fine]
    for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)):
        wgt = (fy if dy else 1.0 - fy) * (fx if dx else 1.0 - fx)
        use = wgt > 0
        rr, cc = r0 + dy * s, c0 + dx * s
        inside = (rr < h) & (cc < w)
        k = np.where(use & inside, row_of[np.where(inside, rr * w + cc, 0)], -1)
        ok &= ~use | (k >= 0)
        kk = np.maximum(k, 0)
        ok &= ~use | (np.einsum("ij,ij->i", nf, normals[ci[kk]]) >= grid.normal_cos)
        ok &= ~use | (np.isfinite(lit_c[kk]).all(axis=1) & (lit_c[kk] <= 1.0).all(axis=1))  # > 1: its display value clips
        if faces is not None:
            ok &= ~use | (faces[fine] == faces[ci[kk]])
        acc += np.where(use[:, None], wgt[:, None] * lit_c[kk], 0.0)
        lo = np.where(use[:, None], np.minimum(lo, disp[kk]), lo)
        hi = np.where(use[:, None], np.maximum(hi, disp[kk]), hi)
    ok &= (hi - lo).max(axis=1) <= grid.tolerance
    filled[fine[ok]] = True
    rgb[fine[ok]] = acc[ok]
    return filled, rgb
