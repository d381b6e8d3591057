"""Several media in the same air (fog and rain together), composited interval by interval."""
import numpy as np
import pytest

from geoweather.physics.media import composite_media
from geoweather.weather.media.fog import Fog, FogMedium
from geoweather.weather.precipitation.rain import RainMedium


def _media():
    fog = FogMedium(Fog(visibility_m=80, top_m=60.0))
    rain = RainMedium(1e-3, (0.30, 0.35, 0.47))
    return fog, rain


def _rays():
    d = np.array([[0, 1, 0], [0, 0.6, 0.8], [0, 0.1, 0.995], [0, 0.8, -0.6], [0, 0, 1], [1, 0, 0]], np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.array([[0, 0, 1.5]] * 5 + [[0, 0, 200.0]])  # the last starts above the fog's top
    dist = np.array([np.inf, np.inf, 40.0, 2.5, np.inf, 7000.0])
    return o, d.astype(np.float32), dist


def _marched(media, rgb, o, d, dist, steps=200000, far=6000.0):
    """The reference: a fine march from far to near, each step's sigma_i from the media's own
    optical depths (both media are clear beyond 5 km, so 6 km stands for infinity)."""
    out = rgb.astype(np.float64).copy()
    for r in range(len(d)):
        end = min(dist[r], far)
        s = np.linspace(0.0, end, steps + 1)
        oo = np.broadcast_to(o[r], (len(s), 3))
        dd = np.broadcast_to(d[r], (len(s), 3))
        taus = [np.diff(np.asarray(m.optical_depth(oo, dd, s), np.float64)) for m in media]
        tot = sum(taus)
        col = sum(t[:, None] * np.asarray(m.color, np.float64) for t, m in zip(taus, media))
        col = np.divide(col, tot[:, None], out=np.zeros_like(col), where=tot[:, None] > 0)
        L = out[r]
        for j in range(steps - 1, -1, -1):
            T = np.exp(-tot[j])
            L = L * T + col[j] * (1 - T)
        out[r] = L
    return out


def test_fog_and_rain_match_a_fine_march_through_both():
    fog, rain = _media()
    o, d, dist = _rays()
    rgb = np.tile(np.array([[0.2, 0.4, 0.9]], np.float32), (len(d), 1))
    got = composite_media([fog, rain], rgb, o, d, dist)
    ref = _marched([fog, rain], rgb, o, d, dist, steps=20000)
    np.testing.assert_allclose(got, ref, atol=2e-3)


def test_media_in_the_same_air_do_not_depend_on_the_order_they_were_given():
    fog, rain = _media()
    o, d, dist = _rays()
    rgb = np.random.default_rng(0).random((len(d), 3)).astype(np.float32)
    np.testing.assert_allclose(composite_media([fog, rain], rgb, o, d, dist),
                               composite_media([rain, fog], rgb, o, d, dist), atol=1e-6)


def test_a_sky_ray_through_fog_and_rain_is_fog_white_not_rain_grey():
    """The defect it fixes: one medium after the other painted the rain's far 1.5 km over the
    whole of the fog (a blue-grey sky above a white fogged street)."""
    fog, rain = _media()
    o, d = np.array([[0, 0, 1.5]]), np.array([[0, 0.6, 0.8]], np.float32)
    sky = np.array([[0.2, 0.4, 0.9]], np.float32)
    got = composite_media([fog, rain], sky, o, d, np.array([np.inf]))[0]
    fog_only = fog.attenuate(sky, o, d, np.array([np.inf]))[0]
    np.testing.assert_allclose(got, fog_only, atol=0.02)
    sequential = rain.attenuate(fog.attenuate(sky, o, d, np.array([np.inf])), o, d, np.array([np.inf]))[0]
    assert np.abs(sequential - fog_only).max() > 0.2  # what the old chain gave


def test_one_medium_composited_alone_is_its_own_attenuate():
    fog, _ = _media()
    o, d, dist = _rays()
    rgb = np.random.default_rng(1).random((len(d), 3)).astype(np.float32)
    np.testing.assert_allclose(composite_media([fog], rgb, o, d, dist), fog.attenuate(rgb, o, d, dist), atol=1e-5)


@pytest.mark.parametrize("dist", [0.0, np.inf])
def test_zero_density_medium_beside_another_changes_nothing_even_to_infinity(dist):
    fog, rain = _media()
    clear = RainMedium(0.0, (0.3, 0.3, 0.3))
    o, d = np.array([[0, 0, 1.5]]), np.array([[0, 1, 0]], np.float32)
    rgb = np.array([[0.5, 0.6, 0.7]], np.float32)
    got = composite_media([fog, clear], rgb, o, d, np.array([dist]))
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, fog.attenuate(rgb, o, d, np.array([dist])), atol=1e-5)


def test_huge_densities_together_give_their_density_weighted_colour():
    thick_fog = FogMedium(Fog(density_per_m=1e3))
    thick_rain = RainMedium(1e3, (0.0, 0.0, 1.0))
    o, d = np.array([[0, 0, 1.5]]), np.array([[0, 1, 0]], np.float32)
    got = composite_media([thick_fog, thick_rain], np.ones((1, 3), np.float32), o, d, np.array([np.inf]))[0]
    np.testing.assert_allclose(got, 0.5 * (thick_fog.color + np.array([0, 0, 1.0])), atol=1e-5)


def test_layers_kernel_equals_the_numpy_composite_shared_and_per_ray_origins():
    from geoweather.physics.media import composite_layers

    fog, rain = _media()
    rng = np.random.default_rng(4)
    n = 4000
    d = rng.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:20, 2] = 0.0  # level rays: parallel to both layers' tops
    dist = np.where(rng.random(n) < 0.3, np.inf, rng.random(n) * 300)
    dist[:5] = 0.0
    rgb = rng.random((n, 3)).astype(np.float32)
    shared = np.broadcast_to(np.array([0, 0, 1.5]), (n, 3))
    per_ray = np.column_stack([np.zeros((n, 2)), rng.uniform(0, 2000, n)])  # some above the fog, some above the rain
    for o in (shared, per_ray):
        oz = o[:1, 2] if o.strides[0] == 0 else o[:, 2]
        np.testing.assert_allclose(composite_layers(rgb, oz, d[:, 2], dist, [fog.layer(), rain.layer()]),
                                   composite_media([fog, rain], rgb, o, d, dist), atol=1e-6)
    assert composite_layers(rgb[:0], shared[:1, 2], d[:0, 2], dist[:0], [fog.layer()]).shape == (0, 3)
