"""The compositor's anti-aliasing stage (`render.antialias`): which pixels, in what layout."""
import numpy as np

from geoweather.contracts import AARequest
from geoweather.render.antialias import from_tiles, requested_pixels, select_pixels, subpixel_offsets, to_tiles
from geoweather.weather.flood.water_aa import MIN_CONTRAST


def test_aa_picks_the_highest_scoring_pixels_within_budget():
    score = np.zeros((10, 10), np.float32)
    score[2, 3], score[5, 5], score[7, 1] = 0.5, 0.2, 0.005  # the last is below MIN_CONTRAST
    np.testing.assert_array_equal(select_pixels(score, 1, min_score=MIN_CONTRAST), [23])
    np.testing.assert_array_equal(select_pixels(score, 5, min_score=MIN_CONTRAST), [23, 55])


def test_zero_budget_or_one_sample_asks_for_nothing():
    score = np.ones(20, np.float32)
    idx, k = requested_pixels([AARequest(score, 0, 4), AARequest(score, 5, 1)])
    assert len(idx) == 0 and k == 1
    none, k = requested_pixels([])
    assert len(none) == 0 and k == 1


def test_select_pixels_with_no_budget_is_empty_not_an_error():
    score = np.arange(10, dtype=np.float32)
    assert len(select_pixels(score, 0)) == 0 and len(select_pixels(score, -3)) == 0


def test_a_request_that_picks_no_pixel_sets_no_grid():
    a = np.zeros(12, np.float32)
    a[[1, 7]] = 1.0
    idx, k = requested_pixels([AARequest(a, 5, 2), AARequest(np.zeros(12, np.float32), 5, 8)])
    np.testing.assert_array_equal(idx, [1, 7])
    assert k == 2  # the empty request's k = 8 would cost these pixels 16x the rays asked for


def test_two_layers_asking_get_the_union_at_the_finer_grid():
    a = np.zeros(12, np.float32)
    b = np.zeros(12, np.float32)
    a[[1, 7]] = 1.0
    b[[7, 9]] = 1.0
    idx, k = requested_pixels([AARequest(a, 5, 2), AARequest(b, 5, 4)])
    np.testing.assert_array_equal(idx, [1, 7, 9])
    assert k == 4


def test_tiles_are_an_exact_permutation_with_each_pixels_grid_as_an_image_tile():
    m, k = 3, 4
    x = np.arange(m * k * k * 2, dtype=np.float32).reshape(-1, 2)  # pixel-major, 2 channels
    t = to_tiles(x, m, k)
    np.testing.assert_array_equal(from_tiles(t, m, k), x.reshape(m, k * k, 2))
    # row r, column p k + c of the k x (m k) image is pixel p's sample r k + c
    img = t.reshape(k, m * k, 2)
    for p in range(m):
        for r in range(k):
            for c in range(k):
                np.testing.assert_array_equal(img[r, p * k + c], x[p * k * k + r * k + c])


def test_subpixel_offsets_are_a_centred_grid_inside_the_pixel():
    off = subpixel_offsets(3)
    np.testing.assert_allclose(off.mean(0), [0.5, 0.5])
    assert off.min() > 0 and off.max() < 1 and len(np.unique(off, axis=0)) == 9
    np.testing.assert_allclose(off[1], [0.5, 1 / 6])  # row-major: x moves first


# --- the stage in the compositor -----------------------------------------------------------------
from geoweather.cameras import Camera  # noqa: E402
from geoweather.render.compositor import render_frame  # noqa: E402
from geoweather.render.tracer import Tracer  # noqa: E402
from geoweather.weather import Fog  # noqa: E402
from geoweather.weather.base import WeatherLayer  # noqa: E402


class Painter(WeatherLayer):
    """An interface that paints every ray a smooth function of its direction (and a mask), asks
    for every pixel at k x k, and records the contexts it was called with."""

    name = "painter"

    def __init__(self, k: int, budget: int):
        self.k, self.budget, self.calls = k, budget, []

    def apply_interface(self, ctx, buf):
        self.calls.append((ctx.subsamples, buf.h, buf.w))
        buf.rgb = (0.5 + 0.5 * buf.dirs).astype(np.float32)
        buf.mask("paint")[:] = (buf.dirs[:, 0] > 0).astype(np.float32)
        if self.budget == 0:
            return None
        return AARequest(np.ones(buf.n, np.float32), self.budget, self.k)


def test_every_pixel_at_2x2_is_the_2x_supersampled_frame(plane_scene):
    # k x k sub-pixel rays at (c + (i + 0.5) / k) are the supersampled frame's rays: the same
    # colour and masks, to the rounding of the two ways the directions are computed
    cam = Camera.look_at([0, 0, 2], [10, 1, 0], width=12, height=8)
    aa = Painter(2, 12 * 8)
    f = render_frame(Tracer(plane_scene, [aa]), cam)
    ss = render_frame(Tracer(plane_scene, [Painter(2, 0)]), cam, supersample=2)
    np.testing.assert_allclose(f.rgb, ss.rgb, atol=1e-6)
    sub, h, w = aa.calls[1]  # the stage's pass: 96 tiles of 2 x 2 side by side, 2 rows of 192
    assert sub is not None and sub.k == 2 and (h, w) == (2, 192) and len(sub.pixels) == 96
    assert aa.calls[0][0] is None  # the frame's own pass has no sub-samples
    np.testing.assert_allclose(f.masks["paint"], ss.masks["paint"], atol=0)
    assert "aa" in f.timings


def test_resampled_pixels_take_the_media_of_their_sub_samples(plane_scene):
    # fog applied by the stage to the sub-samples (their media_dist), not again by the frame's
    # media stage: with every pixel resampled, the frame is the fogged supersampled one
    cam = Camera.look_at([0, 0, 2], [10, 1, 0], width=12, height=8)
    fog = Fog(visibility_m=30.0)
    f = render_frame(Tracer(plane_scene, [Painter(2, 96), fog.prepare(plane_scene, [])]), cam)
    ss = render_frame(Tracer(plane_scene, [Painter(2, 0), fog.prepare(plane_scene, [])]), cam, supersample=2)
    np.testing.assert_allclose(f.rgb, ss.rgb, atol=1e-5)


def test_no_budget_is_no_stage(plane_scene):
    cam = Camera.look_at([0, 0, 2], [10, 1, 0], width=12, height=8)
    p = Painter(4, 0)
    f = render_frame(Tracer(plane_scene, [p]), cam)
    assert len(p.calls) == 1 and "aa" not in f.timings


def test_subsamples_an_interface_replaces_whole_are_not_shaded():
    # the water surface seen from the air: its colour is the reflection's and the refracted
    # ray's, so the AA stage's sub-samples there cost no shading (and no shadow rays)
    from types import SimpleNamespace

    from geoweather.render.compositor import _shade_subsamples

    n = 6
    shaded = []

    class Layer:
        def replaced_rays(self, origins, dirs, hits, t):
            return np.array([True, False, True, False, False, True])

    def shade_hits(origins, dirs, hits, *, known=None, out=None, depth=None):
        todo = np.ones(n, bool) if known is None else ~known
        shaded.append(np.flatnonzero(todo))
        res = np.zeros((n, 3), np.float32) if out is None else out
        res[todo] = 1.0
        return res

    tracer = SimpleNamespace(layers=[Layer()], shade_hits=shade_hits, shows_past_mesh=None)
    rgb = _shade_subsamples(tracer, np.zeros((n, 3)), np.zeros((n, 3)), None, 0.0, np.zeros(n, np.float32))
    np.testing.assert_array_equal(shaded[0], [1, 3, 4])
    np.testing.assert_array_equal(rgb[:, 0], [0, 1, 0, 1, 1, 0])
    tracer.layers = []  # no layer replaces anything: every ray is shaded
    _shade_subsamples(tracer, np.zeros((n, 3)), np.zeros((n, 3)), None, 0.0, np.zeros(n, np.float32))
    np.testing.assert_array_equal(shaded[1], np.arange(n))
