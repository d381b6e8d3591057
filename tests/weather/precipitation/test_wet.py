"""Wet surfaces: film optics against closed forms, depressions, the numba weights against numpy."""
from __future__ import annotations

import numpy as np
import pytest

from geoweather.scene.sources import load_scene
from geoweather.weather.precipitation.rain import Rain
from geoweather.weather.precipitation.wet import (
    MIN_GLOSS,
    depression_depth,
    water_schlick,
    wet_albedo_ratio,
    wet_darkened,
    shared_reflections,
    wet_weights,
)
from geoweather.weather.precipitation._reference import wet_weights_reference


def test_wet_darkening_kernel_equals_its_numpy_form():
    rng = np.random.default_rng(0)
    rgb = rng.random((2000, 3), dtype=np.float32)
    wet = rng.random(2000, dtype=np.float32)
    sel = np.flatnonzero(wet > 0.3)
    albedo = rng.uniform(-0.1, 1.1, (len(sel), 3)).astype(np.float32)  # out of [0, 1]: clipped as the ratio clips
    ref = rgb.copy()
    w = wet[sel, None]
    ref[sel] = rgb[sel] * (1.0 - w + w * wet_albedo_ratio(albedo))
    out = wet_darkened(rgb, sel, wet, albedo)
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=0)
    np.testing.assert_array_equal(np.delete(out, sel, 0), np.delete(rgb, sel, 0))  # dry rows untouched
    np.testing.assert_array_equal(wet_darkened(rgb, sel[:0], wet, albedo[:0]), rgb)  # nothing wet: unchanged


def test_wet_albedo_ratio_reference_values():
    # Lekner & Dorf (1988): a_wet = (1 - r_e)(1 - r_i) a / (1 - a r_i), water n = 1.333
    r_i = 1 - (1 - 0.066) / 1.333**2
    a = np.array([[0.1, 0.5, 0.8]])
    np.testing.assert_allclose(wet_albedo_ratio(a), (1 - 0.066) * (1 - r_i) / (1 - a * r_i), rtol=1e-6)
    assert wet_albedo_ratio(np.array([[0.0, 0.0, 0.0]]))[0, 0] == pytest.approx((1 - 0.066) * (1 - r_i))
    assert np.all(np.diff(wet_albedo_ratio(np.linspace(0, 1, 11)[:, None])[:, 0]) > 0)  # darker darkens more


def test_schlick_at_normal_and_grazing_incidence():
    assert water_schlick(np.array(1.0)) == pytest.approx(((1.333 - 1) / (1.333 + 1)) ** 2)
    assert water_schlick(np.array(0.0)) == pytest.approx(1.0)


def test_depression_depth_of_a_bowl_a_slope_and_a_hole():
    y, x = np.mgrid[-20:21, -20:21] * 0.1
    bowl = -0.3 * np.exp(-(x**2 + y**2) / 0.5)
    d = depression_depth(bowl)
    # the rim is the grid's edge, where the bowl is -0.3 exp(-4) ~ -5 mm
    assert d[20, 20] == pytest.approx(0.3 + bowl[0, 20], abs=1e-9)
    assert depression_depth(0.1 * x).max() == 0.0  # a slope drains
    ring = np.where(np.hypot(x, y) < 1.0, -0.1, 0.0) + np.where(np.abs(np.hypot(x, y) - 1.1) < 0.1, 0.5, 0.0)
    assert depression_depth(ring)[20, 20] == pytest.approx(0.6)
    holed = ring.copy()
    holed[20, 25] = np.inf  # no ground found inside the ring: it drains
    assert depression_depth(holed)[20, 20] == pytest.approx(0.0)


@pytest.mark.parametrize("scene_name", ["synthetic:street", "synthetic:box_under_roof"])
def test_numba_wet_weights_equal_the_numpy_reference(scene_name):
    scene = load_scene(scene_name)
    layer = Rain(count=0, wetness=0.7, puddles=0.6, wind=(0.0, 0.0, 0.0)).prepare(scene, [], seed=0)
    cam = scene.overview_cameras(4, width=96, height=54)[1]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = scene.caster.intersect(o, d)
    labels = np.where(hits.hit, scene.face_labels[np.maximum(hits.face, 0)], 0).astype(np.uint8)
    kw = dict(up=scene.up, wetness=0.7, fall_map=layer.fall_map, puddle_map=layer.puddle_map)
    fast = wet_weights(hits.normal, d, hits.point, hits.hit, labels, **kw)
    ref = wet_weights_reference(hits.normal, d, hits.point, hits.hit, labels, **kw)
    assert (ref.wet > 0).mean() > 0.2 and (ref.gloss > 0).mean() > 0.05  # something to compare
    np.testing.assert_allclose(fast.wet, ref.wet, atol=1e-6)
    np.testing.assert_allclose(fast.gloss, ref.gloss, atol=1e-6)
    w = ref.wet > 0
    np.testing.assert_allclose(fast.mirror_normal[w], ref.mirror_normal[w], atol=1e-6)
    np.testing.assert_array_equal(fast.puddle, ref.puddle)
    if scene_name == "synthetic:street":
        assert ref.puddle.any()  # the dip's puddle is in view


def test_water_and_snow_are_not_wetted():
    from geoweather.conventions import LABELS

    n = np.array([[0.0, 0.0, 1.0]] * 3, np.float32)
    d = np.array([[0.0, 0.8, -0.6]] * 3, np.float32)
    labels = np.array([LABELS["road"], LABELS["water"], LABELS["snow"]], np.uint8)
    ww = wet_weights(n, d, np.zeros((3, 3), np.float32), np.ones(3, bool), labels, up=np.array([0.0, 0, 1]), wetness=1.0)
    assert ww.wet[0] > 0 and ww.wet[1] == 0 and ww.wet[2] == 0


def test_neighbours_share_reflection_rays_only_on_one_film():
    h, w = 4, 6
    gloss = np.full(h * w, 0.1, np.float32)
    puddle = np.zeros(h * w, bool)
    labels = np.ones(h * w, np.uint8)
    depth = np.full(h * w, 10.0, np.float32)
    normals = np.tile(np.float32([0, 0, 1]), (h * w, 1))
    labels[5] = 2  # another surface at (0, 5)
    puddle[13] = True  # a puddle pixel at (2, 1)
    gloss[14] = 0.0  # corner (2, 2) not glossy: (2, 3), (3, 2), (3, 3) trace their own
    depth[7] = 20.0  # a depth jump at (1, 1)
    glossy, src = shared_reflections(gloss, puddle, labels, depth, normals, h=h, w=w, block=2)
    use = dict(zip(glossy.tolist(), src.tolist()))
    assert 14 not in use
    assert use[1] == 0 and use[6] == 0 and use[5] == 5 and use[7] == 7 and use[13] == 13
    assert use[15] == 15 and use[20] == 20 and use[21] == 21
    assert use[12] == 12 and use[18] == 12 and use[19] == 12
    g1, s1 = shared_reflections(gloss, puddle, labels, depth, normals, h=h, w=w, block=1)
    np.testing.assert_array_equal(g1, s1)


def test_reflections_are_only_traced_for_rays_from_above():
    # a ray coming down onto a wet floor is reflected; a ray going up (as every reflected ray
    # does) sees the underside of a surface, whose facing normal points down: neither wet nor
    # reflected, so reflections never recurse
    n = np.array([[0.0, 0.0, 1.0]] * 2, np.float32)
    d = np.array([[0.0, 0.8, -0.6], [0.0, 0.8, 0.6]], np.float32)
    p = np.zeros((2, 3), np.float32)
    ww = wet_weights(n, d, p, np.array([True, True]), np.array([1, 1], np.uint8), up=np.array([0.0, 0, 1]), wetness=1.0)
    assert ww.gloss[0] > MIN_GLOSS and ww.gloss[1] == 0.0


def test_shared_reflections_kernel_equals_its_numpy_definition():
    from geoweather.weather.precipitation._reference import shared_reflections_reference

    rng = np.random.default_rng(5)
    h, w = 37, 53
    n = h * w
    gloss = np.where(rng.random(n) < 0.7, rng.random(n), 0.0).astype(np.float32)
    puddle = rng.random(n) < 0.1
    labels = rng.integers(0, 3, n).astype(np.uint8)
    depth = np.where(rng.random(n) < 0.5, 10.0, rng.uniform(9.0, 11.0, n)).astype(np.float32)
    normals = np.tile(np.float32([0, 0, 1]), (n, 1))
    tilt = rng.random(n) < 0.3
    normals[tilt] = rng.normal(size=(int(tilt.sum()), 3)) * 0.03 + [0, 0, 1]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals.astype(np.float32)
    for block in (1, 2, 3):
        g, s = shared_reflections(gloss, puddle, labels, depth, normals, h=h, w=w, block=block)
        gr, sr = shared_reflections_reference(gloss, puddle, labels, depth, normals, h=h, w=w, block=block)
        np.testing.assert_array_equal(g, gr)
        np.testing.assert_array_equal(s, sr)
        assert block == 1 or (s != g).any()  # some rays are shared


@pytest.mark.parametrize("k, block", [(3, 2), (4, 8), (5, 2), (4, 2), (2, 2)])
def test_shared_reflections_stay_inside_each_aa_subsample_tile(k, block):
    # the AA stage's buffers are k x k tiles side by side, one per pixel (contracts.SubSamples);
    # a film pixel may only reuse a ray of its own pixel's tile, whatever k and the block
    from types import SimpleNamespace

    from geoweather.weather.precipitation.rain import reflection_block

    m = 3
    h, w = k, m * k
    n = h * w
    gloss, puddle = np.full(n, 0.1, np.float32), np.zeros(n, bool)
    labels, depth = np.ones(n, np.uint8), np.full(n, 10.0, np.float32)
    normals = np.tile(np.float32([0, 0, 1]), (n, 1))
    b = reflection_block(block, SimpleNamespace(k=k))
    glossy, src = shared_reflections(gloss, puddle, labels, depth, normals, h=h, w=w, block=b)
    tile = lambda i: (i % w) // k  # noqa: E731
    assert all(tile(a) == tile(s) for a, s in zip(glossy.tolist(), src.tolist()))
    assert reflection_block(block, None) == block
    if k % block == 0:
        assert b == block and (src != glossy).any()  # the block fits the tile: rays are still shared
