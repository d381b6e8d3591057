"""contracts: the types weathers and the renderer share, and that the real ones satisfy them."""
import numpy as np

import geoweather as gw
from geoweather import contracts
from geoweather.render.tracer import Tracer


def _public(proto) -> set[str]:
    return {n for n in dir(proto) if not n.startswith("_")} | set(getattr(proto, "__annotations__", {}))


def test_the_tracer_answers_every_ray_query_a_weather_may_ask(plane_scene):
    tracer = Tracer(plane_scene, [])
    missing = sorted(n for n in _public(contracts.RayQueries) if not hasattr(tracer, n))
    assert missing == []


def test_the_scene_and_its_appearance_and_sky_are_what_the_contracts_say(plane_scene):
    for proto, obj in ((contracts.SceneView, plane_scene), (contracts.FusedAppearance, plane_scene.appearance),
                       (contracts.SkyModel, plane_scene.sky)):
        assert sorted(n for n in _public(proto) if not hasattr(obj, n)) == [], proto.__name__


def test_the_sky_kernel_is_the_sky_to_float32_rounding(rng):
    sky = gw.Sky()
    d = rng.normal(size=(4096, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:8] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0]] * 2  # zenith, nadir, horizon: the branches
    up = np.array([0, 0, 1], np.float32)
    got, ref = sky.radiance_fast(d, up), sky.radiance(d, up)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)  # the tolerance of tests/scene/test_shade_kernels.py


def test_frame_buffers_mask_is_created_once():
    buf = contracts.FrameBuffers(h=2, w=3, origins=np.zeros((6, 3)), dirs=np.zeros((6, 3)), hits=None,
                                 rgb=np.zeros((6, 3)), depth=np.zeros(6), labels=np.zeros(6, np.uint8),
                                 media_dist=np.zeros(6))
    m = buf.mask("water")
    m[0] = 1
    assert buf.n == 6 and buf.mask("water") is m and m.dtype == np.float32


def test_a_layer_with_no_hooks_leaves_the_frame_as_the_scene_renders_it(plane_scene):
    """The hook contract's defaults are no-ops: a WeatherLayer that overrides nothing changes
    no pixel, no depth and no label."""
    from geoweather.render.compositor import render_frame
    from geoweather.weather.base import WeatherLayer

    cam = plane_scene.default_cameras(1, width=16, height=12)[0]
    a = render_frame(Tracer(plane_scene, []), cam)
    b = render_frame(Tracer(plane_scene, [WeatherLayer()]), cam)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth) and np.array_equal(a.labels, b.labels)
