"""The one tile kernel: depth-ordered binning and front-to-back compositing of projected
Gaussians, for scene splats (`raster.splats`) and weather particles (`raster.gaussians`) alike.

The two image models differ in these rules, which are parameters here (`TileRules`), not two kernels:

| rule | scene splats (3DGS's forward pass) | weather particles |
|---|---|---|
| footprint | where alpha reaches `alpha_min` = 1/255: cut2_i = 2 ln(255 o_i) | `sigma_cutoff` standard deviations: cut2 = k^2, tested per pixel (`cut_test`) |
| stop | before the Gaussian that would take T below t_min (`stop_before`) | after it (what it skips adds < t_min) |
| depth | a plane per Gaussian (`zplane`), expected and median | the mean's z (`zplane` = 0), expected |

Per pixel: alpha_i = min(alpha_max, o_i exp(-m2 / 2)), m2 = a dx^2 + 2 b dx dy + c dy^2 at the
pixel centre (+0.5), w_i = alpha_i T_i, C = sum w_i c_i, depth sum w_i z_i(p) / (1 - T).
The state (rgb, trans, zsum, zmed) is carried across calls, so Gaussians rendered in depth
chunks (nearest chunk first) equal rendered at once; a pixel that stopped has trans < 0 (its
T kept in -trans).

One pass may hold two sets of Gaussians (`TileSet`: footprints, rules, scene depth each), the
scene's splats and the weather's particles, in ONE depth order (one sort, one composite, as
WeatherCity does): ids below the first set's size are its Gaussians, the rest the second's. Both
share the pixel's transmittance, so a drop in front of one splat and behind another is composited
between them; each keeps its own rules. The second set's colour, weight, depth and own
transmittance go into a `LayerState` instead of into the state, so the caller can keep the two
apart (the frame composites the particles as a layer, fogged at their own depth), and the first
set's own transmittance is kept too (`LayerState.first_trans`): its alpha and median depth are its
own, as if the particles were not there, and its stop rules read it: particles that saturate a
pixel stop its colour, and the splat behind them goes on (its depth and alpha, not its colour)
until its own T < t_min; the pixel is done then.

The early stop (`composite_kernel`'s early_out, `SplatSettings.early_out`): a tile stops reading
its pairs at the first Gaussian that is at or behind BOTH sets' scene depth at every pixel of the
tile still open, and skips one that is at or behind its own set's there. Exact, the same image bit
for bit (tested on against off), because:

* it compares what the per-pixel depth test compares: the Gaussian's mean camera z (the sort key,
  the same float32 array) against the set's scene camera z (not the plane's depth at the pixel);
* the far depth (`_open_far`) is a max over a superset of the pixels the Gaussian could still
  change: the tile's pixels not yet stopped (with a layer, by the first set's own T, which stops
  later than the pixel's colour T); recomputed only every `FAR_REFRESH_PAIRS` pairs once a pixel
  has stopped, and a stale max is only farther, so fewer pairs are skipped;
* the pairs come nearest first in one depth order over both sets, so every pair after the stop
  is at least as far: each would have been skipped at every open pixel by the per-pixel test;
* a skipped Gaussian changes no state (the per-pixel test rejects it before any write) and the
  rest keep their order, so the float32 sums are the same sums.

A pixel with no scene depth is inf, so any such pixel in a tile (sky, bare splat) disables it
there: it helps tiles wholly covered by nearer geometry (snow cover, water, walls).
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ..jit import numba

TILE_PX = 16
"""Tiles are 16x16 pixels, as in 3DGS: small enough that a tile's depth list is short."""
SPAN_SLACK_PX = 1e-3
"""Row spans of a footprint are widened by this many pixels so that the per-pixel test, not the
rounding of the span's ends, decides which pixels a Gaussian covers."""
PLANE_MIN_DEN = 0.05
"""A Gaussian's plane met at 1 / this of its mean's z or farther (or behind the camera) gives the
far end of its depth clamp instead."""

# float32 constants keep the per-pixel arithmetic in float32 (numba promotes to float64 on a
# Python float literal): ~20% faster, within 3e-7 of float64 on the rain benchmark frame.
_HALF, _TWO, _ONE = np.float32(0.5), np.float32(2.0), np.float32(1.0)
_PLANE_MIN_DEN = np.float32(PLANE_MIN_DEN)


def tile_grid(width: int, height: int) -> tuple[int, int]:
    """(tiles_x, tiles_y) covering a width x height image."""
    return -(-width // TILE_PX), -(-height // TILE_PX)


def tile_order(n_tiles: int, n_threads: int) -> np.ndarray:
    """Tiles strided by the thread count: prange hands each thread a contiguous block of this
    order, i.e. every n-th tile, instead of a band of the image (rain over the sky puts ~7x the
    work in the top half of a street view, measured; a splat's work is not uniform either)."""
    return np.concatenate([np.arange(i, n_tiles, n_threads) for i in range(max(1, n_threads))]).astype(np.int64)


@numba.njit(cache=True)
def bin_kernel(order, rect, tiles_x, n_tiles):
    """Counting sort of (tile, Gaussian) pairs. order: (M,) ids nearest first, so every tile's
    list comes out depth-ordered; rect: (N, 4) int32 inclusive tile x0, y0, x1, y1 per Gaussian.
    -> offsets (tiles + 1,) int64, ids (pairs,) int32: tile k's Gaussians are
    ids[offsets[k]:offsets[k + 1]]."""
    counts = np.zeros(n_tiles + 1, np.int64)
    m = len(order)
    r = np.empty((m, 4), np.int32)  # the rectangles in depth order: read sequentially twice
    for i in range(m):
        r[i] = rect[order[i]]
    for i in range(m):
        for ty in range(r[i, 1], r[i, 3] + 1):
            for tx in range(r[i, 0], r[i, 2] + 1):
                counts[ty * tiles_x + tx + 1] += 1
    offsets = np.cumsum(counts)
    fill = offsets[:-1].copy()
    ids = np.empty(offsets[-1], np.int32)
    for i in range(m):
        g = order[i]
        for ty in range(r[i, 1], r[i, 3] + 1):
            for tx in range(r[i, 0], r[i, 2] + 1):
                kk = ty * tiles_x + tx
                ids[fill[kk]] = g
                fill[kk] += 1
    return offsets, ids


def pair_counts(t0: np.ndarray, t1: np.ndarray, on: np.ndarray) -> np.ndarray:
    """(N,) int64 tile pairs of each Gaussian: its inclusive tile rectangle t0 (N, 2) .. t1 (N, 2), 0 where not on."""
    return np.where(on, (t1[:, 0] - t0[:, 0] + 1).astype(np.int64) * (t1[:, 1] - t0[:, 1] + 1), 0)


def depth_chunks(z: np.ndarray, counts: np.ndarray, max_pairs: int, *, stable: bool = True) -> list[np.ndarray]:
    """Split Gaussians (in z order) into consecutive runs of at most `max_pairs` tile pairs
    (a single Gaussian over the bound still gets its own run). -> list of id arrays.
    stable False: ties in z in any order (numpy's quicksort: 2-3x faster than the stable sort
    on 1M float32 keys, measured; the scene splats' pass, where ties are arbitrary as on the GPU)."""
    touching = np.flatnonzero(counts > 0)
    order = touching[np.argsort(z[touching], kind="stable" if stable else "quicksort")]
    cum = np.cumsum(counts[order])
    chunks, start, base = [], 0, 0
    while start < len(order):
        stop = max(int(np.searchsorted(cum, base + max_pairs, side="right")), start + 1)
        chunks.append(order[start:stop])
        base = int(cum[stop - 1])
        start = stop
    return chunks


# --- the compositing kernel's structured arguments (numba reads namedtuples as tuples) --------
BinnedPairs = namedtuple("BinnedPairs", "offsets ids order tiles_x")
"""The binned pairs: offsets (T + 1,) into ids (the Gaussians of each tile, nearest first),
order (T,) the tiles in the order threads take them, tiles_x tiles per row."""
Footprints = namedtuple("Footprints", "means2d conics ext z zplane opac colors cut2")
"""Per Gaussian (N,): means2d (N, 2), conics (N, 3), ext (N, 2) half-widths of the footprint's
box, z camera z, zplane (N, 3) depth plane dz/du, dz/dv and its clamp half-range (zeros: the
mean's z), opac, colors (N, 3), cut2 squared Mahalanobis radius of the footprint."""
TileState = namedtuple("TileState", "rgb trans zsum zmed")
"""(H, W[, 3]) float32, written in place: rgb, trans (< 0: stopped), zsum, zmed (z where T
crosses 1/2)."""


class TileRules(namedtuple("TileRules", "cut_test alpha_min alpha_max t_min stop_before")):
    """Where the two image models differ: cut_test (skip pixels with m2 > cut2), alpha_min (skip
    alpha below it), alpha_max (clamp), t_min and stop_before (the Gaussian that takes T below
    t_min is not added; else it is, and the pixel stops after it)."""

    __slots__ = ()

    @classmethod
    def particles(cls, alpha_max: float, t_min: float) -> "TileRules":
        """Weather particles: every pixel of the footprint box, no alpha floor, stop after."""
        return cls(True, np.float32(0.0), np.float32(alpha_max), np.float32(t_min), False)

    @classmethod
    def splats(cls, alpha_min: float, alpha_max: float, t_min: float) -> "TileRules":
        """3DGS scene splats (the INRIA rasterizer's rules): the 1/255 floor instead of a cut,
        stop before the Gaussian that would saturate the pixel."""
        return cls(False, np.float32(alpha_min), np.float32(alpha_max), np.float32(t_min), True)


TileSet = namedtuple("TileSet", "fp rules scene_z")
"""One set of Gaussians in a pass: fp its footprints packed (`pack_footprints`: (N, PACK_COLS)
float32, one row a Gaussian), its `TileRules`, and scene_z (H, W) the camera z of the scene it is
depth-tested against (a Gaussian at or behind it is skipped there)."""

PACK_COLS = 16
"""A packed footprint row: 16 float32, 64 bytes, one cache line (`packed_rows` aligns them).
The compositing kernel reads a Gaussian's every value from its row: a tile's Gaussians come in
depth order, i.e. in random order in memory, and read from the eight `Footprints` arrays each
pair cost up to eight cache misses instead of one (1M street splats, the splat bench's three
views and their mirrored ones: one rasterization's process CPU 0.87x, the image bit for bit)."""
P_MX, P_MY, P_CA, P_CB, P_CC, P_CUT2, P_OPAC, P_GU, P_GV, P_ZR, P_R, P_G, P_B, P_EX, P_EY, P_Z = range(PACK_COLS)
"""The columns of a packed row: mean (px), conic a b c, cut2, opacity, depth plane dz/du dz/dv and
its clamp half-range, colour r g b, the footprint box's half-widths, camera z."""


def packed_rows(n: int) -> np.ndarray:
    """(n, PACK_COLS) float32 zeros whose rows start on 64-byte boundaries (one cache line each)."""
    buf = np.zeros(n * PACK_COLS + PACK_COLS, np.float32)
    skip = (-buf.ctypes.data % 64) // 4
    return buf[skip : skip + n * PACK_COLS].reshape(n, PACK_COLS)


@numba.njit(parallel=True, cache=True)
def _pack_kernel(means2d, conics, ext, z, zplane, opac, colors, cut2, out):
    """`Footprints`' arrays (float32, contiguous: means2d (N, 2), conics (N, 3), ext (N, 2), z (N,),
    zplane (N, 3), opac (N,), colors (N, 3), cut2 (N,)) into out (N, PACK_COLS) float32 in place,
    each value in its P_* column."""
    for i in numba.prange(z.shape[0]):
        out[i, P_MX] = means2d[i, 0]
        out[i, P_MY] = means2d[i, 1]
        out[i, P_CA] = conics[i, 0]
        out[i, P_CB] = conics[i, 1]
        out[i, P_CC] = conics[i, 2]
        out[i, P_CUT2] = cut2[i]
        out[i, P_OPAC] = opac[i]
        out[i, P_GU] = zplane[i, 0]
        out[i, P_GV] = zplane[i, 1]
        out[i, P_ZR] = zplane[i, 2]
        out[i, P_R] = colors[i, 0]
        out[i, P_G] = colors[i, 1]
        out[i, P_B] = colors[i, 2]
        out[i, P_EX] = ext[i, 0]
        out[i, P_EY] = ext[i, 1]
        out[i, P_Z] = z[i]


def pack_footprints(fp: Footprints) -> np.ndarray:
    """`Footprints` (float32) -> their packed rows (N, PACK_COLS), the values unchanged."""
    out = packed_rows(len(fp.z))
    _pack_kernel(*(np.ascontiguousarray(a, np.float32) for a in fp), out)
    return out


LayerState = namedtuple("LayerState", "rgb weight zsum trans first_trans first_weight")
"""The second set's own accumulators, (H, W[, 3]) float32 in place: rgb premultiplied colour,
weight its share of the pixel (sum of its w), zsum sum of w z, trans the product of its (1 - a)
(1 where it is absent); and first_trans the FIRST set's own transmittance, the product of its
(1 - a) alone (the splat's own alpha is 1 - it, and its median depth is where it crosses 1/2:
not the pixel's T, which the particles take down too) and first_weight its share of the pixel
(sum of its w, summed here: not 1 - T - weight, a difference of float32 sums). Zero-sized
(`no_layer`): a one-set pass, whose second set is empty (`empty_set`)."""


def no_layer() -> LayerState:
    """A zero-sized `LayerState`: a one-set pass (its second set `empty_set`)."""
    z = np.zeros((0, 0), np.float32)
    return LayerState(np.zeros((0, 0, 3), np.float32), z, z, z, z, z)


def empty_set(first: TileSet) -> TileSet:
    """A second set with no Gaussians (a one-set pass), typed as `first` for numba."""
    return TileSet(first.fp[:0], first.rules, first.scene_z)


FAR_REFRESH_PAIRS = 64
"""A tile recomputes the farthest scene depth over its open pixels every this many pairs once a
pixel has stopped since (a stale value is farther, so only fewer pairs are skipped: exact)."""


@numba.njit(cache=True)
def _open_far(trans, ftrans, has_layer, scene_z_a, scene_z_b, x0, y0, x1, y1):
    """The farthest camera z of each set's scene over the tile's pixels not yet stopped (-inf:
    none open): a Gaussian of that set at or beyond it is skipped at every one of them."""
    fa = -np.inf
    fb = -np.inf
    for yy in range(y0, y1 + 1):
        for xx in range(x0, x1 + 1):
            if (ftrans[yy, xx] if has_layer else trans[yy, xx]) < 0:
                continue
            fa = max(fa, scene_z_a[yy, xx])
            if has_layer:
                fb = max(fb, scene_z_b[yy, xx])
    return fa, fb


@numba.njit(parallel=True, fastmath=False, cache=True)
def composite_kernel(bins, first, second, state, layer, early_out, read):
    """Front-to-back compositing of binned Gaussians (`BinnedPairs`; ids below len(first.fp)
    are `first`'s, the rest `second`'s, each a `TileSet`), one tile per task, into `TileState`
    and the second set into `LayerState` (zero-sized only with an empty second set) in place;
    Gaussian-outer over each footprint's row spans (each pixel still sees its Gaussians nearest
    first), each by its set's `TileRules`. early_out: the scene-depth early stop (the module's
    docstring; the same image bit for bit, off for its test); read (tiles,) int64: each tile's
    pairs composited (neither skipped nor after the tile stopped) are added to it (a separate
    argument: numba drops prange writes into arrays unpacked from tuple arguments)."""
    offsets, ids, order, tiles_x = bins
    rgb, trans, zsum, zmed = state
    lrgb, lweight, lzsum, ltrans, ftrans, fweight = layer
    has_layer = lweight.shape[0] > 0
    # unpacked here, outside the parallel loop (numba passes arrays, not tuples of them, into it)
    pk_a = first.fp
    pk_b = second.fp
    cut_test_a, alpha_min_a, alpha_max_a, t_min_a, stop_before_a = first.rules
    cut_test_b, alpha_min_b, alpha_max_b, t_min_b, stop_before_b = second.rules
    scene_z_a = first.scene_z
    scene_z_b = second.scene_z
    n_first = pk_a.shape[0]
    height, width = trans.shape
    n_tiles = offsets.shape[0] - 1
    for kk in numba.prange(n_tiles):
        k = order[kk]
        x0 = (k % tiles_x) * TILE_PX
        y0 = (k // tiles_x) * TILE_PX
        x1 = min(x0 + TILE_PX, width) - 1
        y1 = min(y0 + TILE_PX, height) - 1
        n_px = (x1 - x0 + 1) * (y1 - y0 + 1)
        row_left = np.zeros(TILE_PX, np.int64)  # pixels of each row not yet stopped
        n_done = 0
        for yy in range(y0, y1 + 1):  # state carried from an earlier depth chunk
            for xx in range(x0, x1 + 1):
                # done: stopped; with a layer, when the first set's own T has (the second set
                # only stops the pixel's colour)
                if (ftrans[yy, xx] if has_layer else trans[yy, xx]) < 0:
                    n_done += 1
                else:
                    row_left[yy - y0] += 1
        zfar_a = np.inf
        zfar_b = np.inf
        if early_out and offsets[k] < offsets[k + 1]:
            zfar_a, zfar_b = _open_far(trans, ftrans, has_layer, scene_z_a, scene_z_b, x0, y0, x1, y1)
        done_at_far = n_done
        n_read = 0
        for j in range(offsets[k], offsets[k + 1]):
            if n_done == n_px:
                break  # every pixel of the tile has stopped
            if early_out and n_done != done_at_far and (j - offsets[k]) % FAR_REFRESH_PAIRS == 0:
                # pixels stopped since: the open pixels' farthest scene depth can only come nearer
                zfar_a, zfar_b = _open_far(trans, ftrans, has_layer, scene_z_a, scene_z_b, x0, y0, x1, y1)
                done_at_far = n_done
            g = ids[j]
            in_second = g >= n_first
            zg = pk_b[g - n_first, P_Z] if in_second else pk_a[g, P_Z]
            if zg >= zfar_a and zg >= zfar_b:
                # every open pixel's scene (both sets') is in front of this Gaussian, and the
                # pairs come nearest first: none behind it adds anything to the tile
                break
            if zg >= (zfar_b if in_second else zfar_a):
                continue  # behind its set's scene at every open pixel of the tile
            n_read += 1
            if in_second:
                g -= n_first
                pk = pk_b
                cut_test, alpha_min, alpha_max, t_min, stop_before = cut_test_b, alpha_min_b, alpha_max_b, t_min_b, stop_before_b
                scene_z = scene_z_b
            else:
                pk = pk_a
                cut_test, alpha_min, alpha_max, t_min, stop_before = cut_test_a, alpha_min_a, alpha_max_a, t_min_a, stop_before_a
                scene_z = scene_z_a
            own_first = has_layer and not in_second  # the first set's own T is kept apart
            mx = pk[g, P_MX]
            my = pk[g, P_MY]
            ca = pk[g, P_CA]
            cb = pk[g, P_CB]
            cc = pk[g, P_CC]
            c2 = pk[g, P_CUT2]
            og = pk[g, P_OPAC]
            gu = pk[g, P_GU]
            gv = pk[g, P_GV]
            zr = pk[g, P_ZR]
            cr = pk[g, P_R]
            cg = pk[g, P_G]
            cbl = pk[g, P_B]
            ex = pk[g, P_EX]
            ey = pk[g, P_EY]
            bx0 = max(x0, int(math.ceil(mx - ex - 0.5)))
            bx1 = min(x1, int(math.floor(mx + ex - 0.5)))
            by0 = max(y0, int(math.ceil(my - ey - 0.5)))
            by1 = min(y1, int(math.floor(my + ey - 0.5)))
            for yy in range(by0, by1 + 1):
                if row_left[yy - y0] == 0:
                    continue  # a stopped row of the tile: nothing to add
                dy = np.float32(yy) + _HALF - my
                # the footprint's span on this row: a dx^2 + 2 b dy dx + c dy^2 <= cut2
                disc = (cb * dy) * (cb * dy) - ca * (cc * dy * dy - c2)
                if disc < 0.0:
                    continue
                root = math.sqrt(disc)
                sx0 = max(bx0, int(math.ceil(mx + (-cb * dy - root) / ca - 0.5 - SPAN_SLACK_PX)))
                sx1 = min(bx1, int(math.floor(mx + (-cb * dy + root) / ca - 0.5 + SPAN_SLACK_PX)))
                bdy = _TWO * cb * dy
                cdy2 = cc * dy * dy
                for xx in range(sx0, sx1 + 1):
                    t = trans[yy, xx]
                    ts = _ONE
                    if own_first:
                        ts = ftrans[yy, xx]
                        if ts < 0:
                            continue  # the first set's own T stopped: the pixel is done
                    elif t < 0:
                        continue  # stopped
                    if zg >= scene_z[yy, xx]:
                        continue  # depth test: the scene is in front of this Gaussian here
                    dx = np.float32(xx) + _HALF - mx
                    m2 = (ca * dx + bdy) * dx + cdy2
                    if cut_test and m2 > c2:
                        continue
                    a = min(alpha_max, og * math.exp(-_HALF * m2))
                    if a < alpha_min:
                        continue
                    # the plane exactly: z / (1 - grad.d / z) (its linearisation is short by
                    # (grad.d / z)^2 of z, which at grazing incidence is not small); a ray that
                    # meets the plane far behind, or never, takes the far clamp. zplane = 0
                    # gives the mean's z exactly (den = 1)
                    den = _ONE - (gu * dx + gv * dy) / zg
                    zp = min(zg + zr, max(zg - zr, zg / den)) if den > _PLANE_MIN_DEN else zg + zr
                    if own_first:
                        # the first set by its OWN transmittance: its stop rules, its median
                        # and alpha as if the layer were not there; its colour by the pixel's T
                        # while that is open (particles that saturate the pixel stop the
                        # colour, not the splat's own depth and alpha behind them)
                        ts_next = ts * (_ONE - a)
                        if stop_before and ts_next < t_min:
                            ftrans[yy, xx] = -ts  # not added; nothing behind it is seen
                            if t >= 0:
                                trans[yy, xx] = -t
                            n_done += 1
                            row_left[yy - y0] -= 1
                            continue
                        if ts > _HALF and ts_next <= _HALF:
                            zmed[yy, xx] = zp
                        if t >= 0:
                            w = a * t
                            rgb[yy, xx, 0] += w * cr
                            rgb[yy, xx, 1] += w * cg
                            rgb[yy, xx, 2] += w * cbl
                            zsum[yy, xx] += w * zp
                            fweight[yy, xx] += w
                            t = t * (_ONE - a)
                            trans[yy, xx] = -t if t < t_min else t
                        if ts_next < t_min:
                            ftrans[yy, xx] = -ts_next
                            if t >= 0:
                                trans[yy, xx] = -t
                            n_done += 1
                            row_left[yy - y0] -= 1
                        else:
                            ftrans[yy, xx] = ts_next
                        continue
                    t_next = t * (_ONE - a)
                    if stop_before and t_next < t_min:
                        trans[yy, xx] = -t  # 3DGS: this Gaussian is not added; the pixel stops
                        if not has_layer:  # with a layer, the pixel is done when the first set is
                            n_done += 1
                            row_left[yy - y0] -= 1
                        continue
                    w = a * t
                    if in_second:  # a second set comes with its layer
                        lrgb[yy, xx, 0] += w * cr
                        lrgb[yy, xx, 1] += w * cg
                        lrgb[yy, xx, 2] += w * cbl
                        lweight[yy, xx] += w
                        lzsum[yy, xx] += w * zp
                        ltrans[yy, xx] *= _ONE - a
                    else:
                        rgb[yy, xx, 0] += w * cr
                        rgb[yy, xx, 1] += w * cg
                        rgb[yy, xx, 2] += w * cbl
                        zsum[yy, xx] += w * zp
                        if t > _HALF and t_next <= _HALF:
                            zmed[yy, xx] = zp
                    if t_next < t_min:
                        # stops after it: everything behind can add at most t_next < t_min
                        trans[yy, xx] = -t_next
                        if not has_layer:
                            n_done += 1
                            row_left[yy - y0] -= 1
                    else:
                        trans[yy, xx] = t_next
        read[k] += n_read


@numba.njit(parallel=True, cache=True)
def finish_kernel(trans, zsum, zmed, norms):
    """alpha = 1 - |T|; expected and median depth as distances along the ray (norms (H, W):
    ray length per unit camera z); inf where nothing was composited."""
    h, w = trans.shape
    alpha = np.empty((h, w), np.float32)
    depth = np.empty((h, w), np.float32)
    med = np.empty((h, w), np.float32)
    for y in numba.prange(h):
        for x in range(w):
            a = 1.0 - abs(trans[y, x])
            alpha[y, x] = a
            depth[y, x] = zsum[y, x] / a * norms[y, x] if a > 0 else np.inf
            med[y, x] = zmed[y, x] * norms[y, x]
    return alpha, depth, med
