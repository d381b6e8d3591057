import copy

import numpy as np

from geoweather.render.tracer import Tracer
from geoweather.scene import MeshAppearance


def test_fused_mesh_shading_matches_numpy_lambert(street):
    cam = street.overview_cameras(3, width=64, height=36)[1]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    tr = Tracer(street)
    hits = tr.intersect(o, d)
    ob = np.broadcast_to(o, d.shape)
    fused = MeshAppearance(street.appearance.face_albedo, fused=True).shade(tr, ob, d, hits)
    plain = MeshAppearance(street.appearance.face_albedo, fused=False).shade(tr, ob, d, hits)
    h = hits.hit
    close = np.isclose(fused[h], plain[h], rtol=1e-5, atol=1e-6).all(axis=1)
    # Float32 rounding may flip a shadow ray exactly at a shadow edge: at most a handful.
    assert close.mean() > 0.999, close.mean()
    assert np.isfinite(fused).all()


def test_sky_kernel_matches_numpy_sky_radiance(street, rng):
    d = rng.normal(size=(5000, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # and directions at the sun disk's edge, the horizon and straight up, where the branches switch
    sun = street.sky.sun.dir
    edge = (sun + 0.014 * rng.normal(size=(500, 3))).astype(np.float32)
    edge /= np.linalg.norm(edge, axis=1, keepdims=True)
    special = np.array([[1, 0, 0], [0, 0, 1], [0, 0, -1], [0.6, 0.8, 0]], np.float32)
    d = np.concatenate([d, edge, special, sun[None]])
    tr = Tracer(street)
    ref = street.sky.radiance(d, street.up)
    got = tr.sky(d)
    assert got.dtype == np.float32 and got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)


def test_fused_shading_answers_misses_with_the_sky_and_leaves_known_rays(street, rng):
    cam = street.overview_cameras(3, width=64, height=36)[1]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    tr = Tracer(street)
    assert tr.fused_shading
    hits = tr.intersect(o, d)
    assert (~hits.hit).any() and hits.hit.any()  # the view has sky and surfaces
    ob = np.broadcast_to(o, d.shape)
    fused = tr.shade_hits(ob, d, hits)
    # the reference: numpy lambert on the hits, numpy Sky.radiance on the misses
    ref = MeshAppearance(street.appearance.face_albedo, fused=False).shade(tr, ob, d, hits)
    miss = ~hits.hit
    ref[miss] = street.sky.radiance(d[miss], street.up)
    np.testing.assert_allclose(fused[miss], ref[miss], rtol=1e-5, atol=1e-6)
    close = np.isclose(fused, ref, rtol=1e-5, atol=1e-6).all(axis=1)
    assert close.mean() > 0.999, close.mean()
    # known rays keep the caller's values; the others are shaded as without them
    known = rng.random(len(d)) < 0.3
    out = np.full((len(d), 3), 7.0, np.float32)
    got = tr.shade_hits(ob, d, hits, known=known, out=out)
    assert got is out
    assert (got[known] == 7.0).all()
    np.testing.assert_array_equal(got[~known], fused[~known])


def test_shade_hits_with_known_rays_agrees_between_the_fused_and_general_paths(street, rng):
    cam = street.overview_cameras(3, width=48, height=27)[2]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    ob = np.broadcast_to(o, d.shape)
    fast = Tracer(street)
    hits = fast.intersect(o, d)
    known = rng.random(len(d)) < 0.5
    a = fast.shade_hits(ob, d, hits, known=known, out=np.zeros((len(d), 3), np.float32))
    # the general path: a numpy-lambert appearance is not fused, so the tracer shades the
    # unknown rays through `shade` (gathering their hits) and the sky through Sky.radiance
    street_plain = copy.copy(street)
    street_plain.appearance = MeshAppearance(street.appearance.face_albedo, fused=False)
    general = Tracer(street_plain)
    assert fast.fused_shading and not general.fused_shading
    b = general.shade_hits(ob, d, hits, known=known, out=np.zeros((len(d), 3), np.float32))
    assert (a[known] == 0).all() and (b[known] == 0).all()
    close = np.isclose(a, b, rtol=1e-5, atol=1e-6).all(axis=1)
    assert close.mean() > 0.999, close.mean()
