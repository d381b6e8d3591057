"""The fused water kernels against their plain numpy references."""
import numpy as np
import pytest

import geoweather as gw
from data_gen import MeshBuilder
from geoweather.scene import Scene
from geoweather.scene.appearance import MeshAppearance
from geoweather.physics import optics
from geoweather.weather.flood import _reference as R
from geoweather.weather.flood import water as W


def unit(v):
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


@pytest.fixture(scope="module")
def surface():
    b = MeshBuilder()
    b.add_quad((-10, -10, 0), (20, 0, 0), (0, 20, 0), "road", (0.3, 0.3, 0.3))
    m = b.build()
    scene = Scene("q", m.vertices, m.faces, m.face_labels, MeshAppearance(m.face_albedo))
    return gw.Flood(lobe_sharpness=400.0).prepare(scene, []).surface


@pytest.mark.parametrize("reflectance", [None, 0.3])
def test_surface_optics_kernel_matches_numpy(surface, reflectance):
    import dataclasses

    if reflectance is not None:
        surface = dataclasses.replace(surface, optics=dataclasses.replace(surface.optics, reflectance=reflectance))
    rng = np.random.default_rng(0)
    n = 5000
    d = unit(rng.normal(size=(n, 3)) * [1, 1, 0.3] - [0, 0, 0.5])
    nrm = unit(rng.normal(size=(n, 3)) * [0.2, 0.2, 1] + [0, 0, 3])
    d[:3] = [[0, 0, -1], [1, 0, 0], [0, 0, -1]]  # normal incidence (mirror straight up), grazing
    nrm[:3] = [[0, 0, 1], [0, 0, 1], [0.0, 0.6, 0.8]]
    par = rng.integers(0, 4, n)
    front = np.einsum("ij,ij->i", d, nrm) < 0  # the back of a facet refracts nothing (R = 1)
    ref = R.surface_optics(surface, d, nrm, par)
    fast = W.surface_optics(surface, d, nrm, par)
    np.testing.assert_allclose(fast[0], ref[0], atol=2e-6)
    for a, b in zip(fast[1:3], ref[1:3]):
        np.testing.assert_allclose(a, b, atol=2e-5)
    np.testing.assert_allclose(fast[3][front], ref[3][front], atol=2e-5)


def test_screen_lookup_kernel_matches_numpy():
    b = MeshBuilder()
    b.add_quad((-10, -10, 0), (20, 0, 0), (0, 20, 0), "road", (0.3, 0.3, 0.3), nu=5, nv=5)
    b.add_box((-1, -1, 0), (1, 1, 2), "car", (0.6, 0.1, 0.1))
    m = b.build()
    scene = Scene("q", m.vertices, m.faces, m.face_labels, MeshAppearance(m.face_albedo))
    cam = gw.Camera.look_at((-6, -5, 4), (0, 0, 0.5), width=80, height=60)
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = scene.caster.intersect(o, d)
    screen = W.ScreenCache(cam, np.zeros((len(d), 3), np.float32), hits.point, hits.normal, hits.hit)
    rng = np.random.default_rng(1)
    # secondary rays from random points above the ground toward random directions
    so = rng.uniform([-8, -8, 0.2], [8, 8, 3], (4000, 3)).astype(np.float32)
    sd = unit(rng.normal(size=(4000, 3)))
    h = scene.caster.intersect(so, sd)
    ok1, pix1 = W._screen_lookup(screen, h)
    ok0, pix0 = R.screen_lookup(screen, h)
    assert ok0.sum() > 100
    assert np.mean(ok1 != ok0) < 1e-3  # float32 rounding at the acceptance thresholds
    np.testing.assert_array_equal(pix1[ok1 & ok0], pix0[ok1 & ok0])
    # an accepted pixel really sees that point: within its footprint (long at grazing angles)
    gap = np.linalg.norm(hits.point[pix1[ok1]] - h.point[ok1], axis=1)
    dist = np.linalg.norm(h.point[ok1] - cam.origin, axis=1)
    assert (gap <= W.REUSE_FOOTPRINTS * W.MAX_FOOTPRINT_STRETCH * dist / cam.fx).all()
    assert np.median(gap / (dist / cam.fx)) < 1.5  # typically within about a pixel footprint


def test_aa_score_kernel_matches_numpy():
    from geoweather.weather.flood import water_aa

    rng = np.random.default_rng(2)
    h, w = 37, 53
    rgb = rng.uniform(0, 1.3, (h, w, 3)).astype(np.float32)
    water = rng.random((h, w)) < 0.3
    normals = np.where(water[..., None], unit(rng.normal(size=(h, w, 3)) * [0.1, 0.1, 1] + [0, 0, 2]), 0).astype(np.float32)
    np.testing.assert_allclose(water_aa.aa_scores(rgb, water, normals), R.aa_scores(rgb, water, normals), atol=1e-6)


@pytest.mark.parametrize("shape", [(1, 1), (1, 5), (5, 1), (2, 2), (3, 7), (6, 1), (0, 4), (4, 0), (9, 11)])
def test_aa_score_kernel_matches_numpy_where_the_frame_holds_nan(shape):
    """A NaN pixel's steps count as no contrast in both (session 9 review L8: numba's max dropped
    NaN where numpy's propagated it, so 22 of 160 small frames disagreed): the scores stay finite
    and the pixel's other neighbours score their own steps."""
    from geoweather.weather.flood import water_aa

    for seed in range(12):
        rng = np.random.default_rng(seed)
        h, w = shape
        rgb = rng.uniform(0, 1.3, (h, w, 3)).astype(np.float32)
        rgb[rng.random((h, w, 3)) < 0.2] = np.nan
        water = rng.random((h, w)) < 0.6
        normals = np.where(water[..., None], unit(rng.normal(size=(h, w, 3)) * [0.1, 0.1, 1] + [0, 0, 2]), 0).astype(np.float32)
        got = water_aa.aa_scores(rgb, water, normals)
        assert np.isfinite(got).all()
        np.testing.assert_allclose(got, R.aa_scores(rgb, water, normals), atol=1e-6)


@pytest.mark.parametrize("rows", [(0, 1), (36, 37), (10, 13), (0, 0)], ids=["top_row", "bottom_row", "band", "no_water"])
def test_aa_score_kernel_on_water_in_a_few_rows(rows):
    """The kernel's luminance covers only the rows within 2 of water (the rest of its table is
    never set): water in the first, the last, a band of rows or none scores as the definition."""
    from geoweather.weather.flood import water_aa

    rng = np.random.default_rng(5)
    h, w = 37, 53
    rgb = rng.uniform(0, 1.3, (h, w, 3)).astype(np.float32)
    water = np.zeros((h, w), bool)
    water[rows[0]:rows[1]] = rng.random((rows[1] - rows[0], w)) < 0.6
    normals = np.where(water[..., None], unit(rng.normal(size=(h, w, 3)) * [0.1, 0.1, 1] + [0, 0, 2]), 0).astype(np.float32)
    got = water_aa.aa_scores(rgb, water, normals)
    np.testing.assert_allclose(got, R.aa_scores(rgb, water, normals), atol=1e-6)
    assert (got > 0).any() == water.any()


@pytest.mark.parametrize("b", range(1, 9))
@pytest.mark.parametrize("hw", [(1, 1), (1, 9), (9, 1), (2, 3), (5, 7), (13, 17)])
def test_interleave_window_sources_at_frame_edges_and_odd_blocks(b, hw):
    """Window sources and fill-missing against their definitions where the kernels' b-pixel
    border matters: odd blocks (the far offset reaches b), b = 8 (bit 63 of the lacking mask),
    frames smaller than a block (1 x 1, 1 x N, N x 1), whole images and ragged halves of them."""
    h, w = hw
    rng = np.random.default_rng(b)
    full = W.Interleave.image(h, w, b)
    for il in (full, full.take(np.sort(rng.choice(h * w, max(1, h * w // 2), replace=False)))):
        src = W._interleave_sources(il)
        np.testing.assert_array_equal(src, R.interleave_window_sources(il))
        ref_rows, ref_groups, ref_src = R.interleave_fill_missing(il, src)
        rows, groups = W._interleave_fill_missing(il, src)
        np.testing.assert_array_equal(rows, ref_rows)
        np.testing.assert_array_equal(groups, ref_groups)
        np.testing.assert_array_equal(src, ref_src)


def test_interleave_fill_missing_refuses_more_than_64_groups():
    il = W.Interleave.image(20, 20, 9)
    with pytest.raises(ValueError, match="at most 64 groups"):
        W._interleave_fill_missing(il, W._interleave_sources(il))


def test_interleave_source_table_refuses_more_rays_than_its_ids_hold():
    """The int32 source table (`SOURCE_DTYPE`) holds ids below 2^31: a batch whose rays x groups
    pass it is refused with a clear error, not wrapped (a frame of 2^31 rays is not allocated to
    show it)."""
    W._check_source_ids(np.iinfo(W.SOURCE_DTYPE).max // 64, 64)  # the largest that fits
    with pytest.raises(ValueError, match="source table"):
        W._check_source_ids(np.iinfo(W.SOURCE_DTYPE).max // 64 + 1, 64)


def test_interleave_source_ids_of_missing_groups_past_the_dtype_are_refused(monkeypatch):
    """The stores that overflow are the missing pairs' -1 - j, and there are more of them than
    rays (J <= m G, not m): a 2 x 40 frame at 8 x 8 blocks has 80 rays but 240 missing pairs,
    past an int8 table (a monkeypatched SOURCE_DTYPE standing in for int32 at 2^31). Both
    `_interleave_sources` and `_interleave_fill_missing` refuse it before any store."""
    il = W.Interleave.image(2, 40, 8)
    src = R.interleave_window_sources(il).astype(np.int8)
    assert len(il.block) <= np.iinfo(np.int8).max < len(R.interleave_fill_missing(il, src.astype(np.int32))[0])
    monkeypatch.setattr(W, "SOURCE_DTYPE", np.int8)
    with pytest.raises(ValueError, match="80 rays x 64 side groups exceed the int8 source table"):
        W._interleave_sources(il)
    with pytest.raises(ValueError, match="80 rays x 64 side groups exceed the int8 source table"):
        W._interleave_fill_missing(il, src)


@pytest.mark.parametrize("block", [1, 2, 4], ids=["1x1", "2x2", "4x4"])
@pytest.mark.parametrize("subset", ["image", "water_edge", "subpixels", "image_tiles", "water_edge_tiles"])
def test_interleave_kernels_match_numpy(subset, block):
    rng = np.random.default_rng(3)
    if subset == "subpixels":
        il = W.Interleave.subpixels(50, 3, block)  # k = 3: blocks with missing mates inside each pixel
    else:
        il = W.Interleave.image(37, 51, block, window=not subset.endswith("_tiles"))
        if subset.startswith("water_edge"):  # a ragged subset of the image: many sources missing
            il = il.take(np.sort(rng.choice(37 * 51, 900, replace=False)))
    src = W._interleave_sources(il)
    np.testing.assert_array_equal(src, R.interleave_sources(il) if il.pixel is None else R.interleave_window_sources(il))
    assert src.shape == (len(il.block), block * block)
    assert (src[np.arange(len(src)), il.parity] == np.arange(len(src))).all()  # its own group: the ray itself
    ref_rows, ref_groups, ref_src = R.interleave_fill_missing(il, src)
    # odd sizes, ragged subsets: sources missing (a whole image's windows always find one)
    assert (len(ref_rows) == 0) == (block == 1 or subset == "image")
    rows, groups = W._interleave_fill_missing(il, src)
    np.testing.assert_array_equal(rows, ref_rows)
    np.testing.assert_array_equal(groups, ref_groups)
    np.testing.assert_array_equal(src, ref_src)
    assert (src != -1 - len(rows)).all() and (src >= -len(rows)).all()  # every group has a source now
    # each missing group is traced once per block, by a ray of that block, for that block's rays
    for j in range(len(rows)):
        users = np.nonzero(src == -1 - j)[0]
        assert len(users) and (np.asarray(il.block)[users] == il.block[rows[j]]).all()
    m = len(il.block)
    rules = [optics.lobe_rule(1000.0, points=17).grouped(block * block)]
    if block <= 2:
        rules += [optics.lobe_rule(1000.0, points=5, rule="climatenerf").grouped(block * block),
                  optics.lobe_rule(1000.0, points=13).grouped(block * block)]
    for rule in rules:
        p = rule.per_parity
        centre, own = rng.random((m, 3), dtype=np.float32), rng.random((p * m, 3), dtype=np.float32)
        missing = rng.random((p * len(rows), 3), dtype=np.float32)
        fast = W._interleave_combine(centre, own, src, missing, rule)
        np.testing.assert_array_equal(fast, R.interleave_combine(centre, own, src, missing, rule))


@pytest.mark.parametrize("window", [True, False], ids=["window", "tiles"])
def test_interleave_fill_missing_of_a_lone_pixel_traces_every_group_itself(window):
    """A ray with no other nearby (a water pixel alone in its 4 x 4 block and window): it traces
    all 15 other groups itself, as the full rule would."""
    il = W.Interleave.image(8, 8, 4, window=window).take(np.array([5]))
    src = W._interleave_sources(il)
    rows, groups = W._interleave_fill_missing(il, src)
    assert list(rows) == [0] * 15 and sorted(groups) == sorted(set(range(16)) - {int(il.parity[0])})


def test_interleave_fill_missing_of_no_rays():
    il = W.Interleave.image(8, 8, 4).take(np.zeros(0, np.int64))  # a window over no rays
    src = W._interleave_sources(il)
    rows, groups = W._interleave_fill_missing(il, src)
    assert src.shape == (0, 16) and len(rows) == 0 and len(groups) == 0


def test_lobe_rule_grouped_keeps_its_points_and_weights():
    rule = optics.lobe_rule(1000.0, points=17)
    for g in (1, 4, 16):
        r = rule.grouped(g)
        assert r.groups == g and r.n_points == 17 and r.w0 == rule.w0 and r.w1 == rule.w1
        np.testing.assert_array_equal(np.sort(r.side.reshape(-1, 3), axis=0), np.sort(rule.side.reshape(-1, 3), axis=0))
        np.testing.assert_array_equal(r.grouped(4).side, rule.side)
    with pytest.raises(ValueError, match="equal groups"):
        optics.lobe_rule(1000.0, points=13).grouped(16)
    mirror = optics.lobe_rule(float("inf")).grouped(16)
    assert mirror.per_parity == 0 and mirror.groups == 16


@pytest.mark.parametrize("calm", [False, True], ids=["waves", "calm"])
@pytest.mark.parametrize("shared_origin", [True, False], ids=["camera", "per_ray_origins"])
def test_fused_crossings_match_the_numpy_reference(surface, calm, shared_origin):
    import dataclasses

    from geoweather.physics import waves

    if calm:
        surface = dataclasses.replace(surface, field=waves.make_wave_field(waves.WaveSpec(amplitude_m=0.0), seed=0))
    rng = np.random.default_rng(3)
    n = 6000
    level = surface.level_plane.offset
    d = unit(rng.normal(size=(n, 3)) * [1, 1, 0.4])
    d[:20, 2] = 0.0  # parallel to the water (never crosses), from above, inside the slab and below
    d[:20] = unit(d[:20])
    if shared_origin:
        o = np.broadcast_to(np.array([0.5, -1.0, level + 1.5], np.float32), (n, 3))
    else:  # origins above, inside the wave slab and under the water (a submerged camera)
        o = (rng.uniform(-5, 5, size=(n, 3)) * [1, 1, 0.3] + [0, 0, level]).astype(np.float32)
        o[:20, 2] = level + np.linspace(-0.5, 0.5, 20)
    hit_t = np.where(rng.random(n) < 0.3, np.inf, rng.uniform(0.5, 40, n)).astype(np.float32)
    fast = surface.cross(o, d, hit_t, 0.3)
    ref = R.cross(surface, o, d, hit_t, 0.3)
    # the candidate test in float64 (kernel) and float32 (reference): the same rays but at the slab's edge
    assert (fast.cand == ref.cand).mean() > 0.999
    both = fast.cand & ref.cand
    np.testing.assert_array_equal(fast.in_air[both], ref.in_air[both])
    np.testing.assert_array_equal(fast.in_air[~fast.cand], True)
    fin = both & np.isfinite(ref.s)
    np.testing.assert_array_equal(np.isfinite(fast.s[both]), np.isfinite(ref.s[both]))
    assert fin.sum() > 500
    np.testing.assert_allclose(fast.s[fin], ref.s[fin], atol=1e-4)  # float32 phases, 1e-6 m residual
    assert (fast.meets[both] == ref.meets[both]).mean() > 0.999  # a crossing at the scene hit may flip
    m = fast.meets & ref.meets
    # (the normal comes from float32 phases along the ray: ~1e-4 within 100 m, coarser beyond)
    near = m & (ref.s < 100.0)
    np.testing.assert_allclose(fast.normal[near], ref.normal[near], atol=1e-4)
    np.testing.assert_allclose(fast.normal[m], ref.normal[m], atol=2e-3)
    np.testing.assert_allclose(fast.point[m], ref.point[m], atol=2e-4)
    rest = ~fast.meets & ~ref.meets
    np.testing.assert_array_equal(fast.point[rest], np.broadcast_to(o, (n, 3))[rest])
    assert not fast.meets[:20][np.abs(d[:20, 2]) == 0].any()  # parallel rays never cross


@pytest.mark.parametrize("mode", ["extent", "basin", "unbounded"])
def test_wet_rows_kernel_matches_is_wet(surface, mode):
    """`WaterSurface.wet_rows` (the extent test over rows in one kernel) against `is_wet` on the
    gathered rows, on points inside, outside and on the edge of the scene's extent."""
    import dataclasses

    srf = surface
    if mode == "basin":  # a map over part of the extent: wet cells in a checkerboard
        from geoweather.geometry.basin import HeightMap

        wet_map = HeightMap(srf.level_plane, -4.0, -4.0, 1.0, np.zeros((8, 8)))
        srf = dataclasses.replace(srf, wet=(np.add.outer(np.arange(8), np.arange(8)) % 2 == 0), wet_map=wet_map)
    elif mode == "unbounded":
        srf = dataclasses.replace(srf, extent=None)
    rng = np.random.default_rng(4)
    pts = np.concatenate([rng.uniform(-14, 14, (3000, 3)), [[10.0, 0.0, 0.4], [-10.0, -10.0, 0.4]]]).astype(np.float32)
    rows = np.sort(rng.choice(len(pts), 2000, replace=False))
    rows = np.concatenate([rows, [len(pts) - 2, len(pts) - 1]])
    got = srf.wet_rows(pts, rows)
    np.testing.assert_array_equal(got, srf.is_wet(pts[rows]))
    assert mode == "unbounded" or (0 < got.sum() < len(rows))
    assert srf.wet_rows(pts, np.zeros(0, np.int64)).shape == (0,)


def test_interleave_window_takes_the_nearest_source_of_each_parity():
    """In a full image each ray's sources lie within its centred 4 x 4 window (row and column
    offsets -1..2), one of each parity; at the image's border the window reaches the other way."""
    h, w = 9, 11
    il = W.Interleave.image(h, w, 4)
    src = W._interleave_sources(il)
    r, c = np.divmod(np.arange(h * w), w)
    sr, sc = np.divmod(src, w)
    dr, dc = sr - r[:, None], sc - c[:, None]
    assert (np.abs(dr) <= 3).all() and (np.abs(dc) <= 3).all()
    inner = (r >= 1) & (r < h - 2) & (c >= 1) & (c < w - 2)
    assert (dr[inner] >= -1).all() and (dr[inner] <= 2).all() and (dc[inner] >= -1).all() and (dc[inner] <= 2).all()
    assert (il.parity[src] == np.arange(16)[None, :]).all()


def test_rippled_normals_kernel_matches_numpy():
    """Tilted where a ripple gradient is not zero (NaN counts: it is not zero), bit for bit the
    wave normal where it is zero (also -0.0), and None leaves the normals as they are."""
    rng = np.random.default_rng(5)
    n = unit(rng.normal(size=(500, 3)) + [0, 0, 3])
    g = rng.normal(scale=0.1, size=(500, 3)) * (rng.random((500, 1)) < 0.5)
    g[:20] = -0.0
    g[20, 1] = np.nan
    g[21] = [1e-300, 0.0, 0.0]  # a tilt too small to change the normal, still a tilted row
    out = W.rippled_normals(n, g)
    np.testing.assert_array_equal(out, R.rippled_normals(n, g))
    np.testing.assert_array_equal(out[:20], n[:20])
    assert np.isnan(out[20]).all() and out.dtype == np.float32
    assert W.rippled_normals(n, None) is n
    assert W.rippled_normals(n[:0], g[:0]).shape == (0, 3)


def test_rippled_normals_with_fewer_gradient_rows_than_normals_is_refused():
    """The kernel reads one gradient row per normal: a short gradient is an error naming both
    counts, not a read past its end (it returned garbage such as NaN)."""
    n = np.tile(np.float32([[0.0, 0.0, 1.0]]), (4, 1))
    with pytest.raises(ValueError, match="2 gradient rows for 4 normals"):
        W.rippled_normals(n, np.zeros((2, 3)))
