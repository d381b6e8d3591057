"""The water's secondary rays on a coarser pixel grid (`Flood.interface_scale`,
`water.CoarseSecondary`): the fill between grid pixels on synthetic grids, and frames against
the full-rate frame (the reference, interface_scale = 1)."""
from __future__ import annotations

import numpy as np
import pytest

import geoweather as gw
from geoweather.config import ConfigError
from geoweather.weather.flood import _reference as R
from geoweather.weather.flood import water as W

UP = np.array([0.0, 0.0, 1.0], np.float32)


def _grid(h, w, *, scale=2, tol=2.0 / 255.0, normal_cos=0.9995):
    return W.CoarseSecondary(h, w, scale, tol, normal_cos)


def _all_water(h, w, lit_of, *, scale=2):
    """Every pixel of an h x w frame is water: pix, coarse mask, the coarse rays' radiance."""
    pix = np.arange(h * w)
    r, c = np.divmod(pix, w)
    coarse = (r % scale == 0) & (c % scale == 0)
    lit = lit_of(r, c).astype(np.float32)
    return pix, coarse, lit, np.tile(UP, (h * w, 1))


FILLS = pytest.mark.parametrize("fill", [W.coarse_fill, R.coarse_fill], ids=["kernel", "reference"])


def _ramp(r, c):
    v = 0.3 + 0.0004 * r + 0.0003 * c  # under a code of sRGB between grid pixels 2 apart
    return np.stack([v, 0.9 * v, 0.8 * v], 1)


@FILLS
def test_a_smooth_ramp_is_filled_bilinearly_exactly_between_grid_pixels(fill):
    h, w = 5, 7  # odd: the last row and column are on the grid
    pix, coarse, lit, nrm = _all_water(h, w, _ramp)
    filled, rgb = fill(pix, coarse, lit[coarse], nrm, _grid(h, w))
    np.testing.assert_array_equal(filled, ~coarse)
    np.testing.assert_allclose(rgb[~coarse], lit[~coarse], rtol=1e-6)


@FILLS
def test_scale_three_fills_with_its_bilinear_weights(fill):
    h, w = 7, 7
    pix, coarse, lit, nrm = _all_water(h, w, _ramp, scale=3)
    filled, rgb = fill(pix, coarse, lit[coarse], nrm, _grid(h, w, scale=3))
    np.testing.assert_array_equal(filled, ~coarse)
    np.testing.assert_allclose(rgb[~coarse], lit[~coarse], rtol=1e-6)


@FILLS
def test_the_water_edge_traces_its_own_rays(fill):
    """A grid pixel that is not water (the shore, an occluder) leaves every pixel that would mix
    it to trace its own; the rest are filled."""
    h, w = 5, 5
    pix, coarse, lit, nrm = _all_water(h, w, _ramp)
    keep = pix != 2 * w + 2  # the grid pixel (2, 2) is dry
    pix, coarse, lit, nrm = pix[keep], coarse[keep], lit[keep], nrm[keep]
    filled, _ = fill(pix, coarse, lit[coarse], nrm, _grid(h, w))
    r, c = np.divmod(pix, w)
    near = (np.abs(r - 2) <= 1) & (np.abs(c - 2) <= 1)  # the pixels that mix (2, 2)
    np.testing.assert_array_equal(filled, ~coarse & ~near)


@FILLS
def test_a_reflected_edge_above_the_tolerance_is_traced_and_tolerance_zero_fills_only_equal_neighbours(fill):
    h, w = 5, 9
    step = lambda r, c: np.where(c[:, None] >= 4, 0.8, 0.1) * np.ones((1, 3))  # noqa: E731 - a skyline at column 4
    pix, coarse, lit, nrm = _all_water(h, w, step)
    filled, rgb = fill(pix, coarse, lit[coarse], nrm, _grid(h, w, tol=0.0))
    c = pix % w
    np.testing.assert_array_equal(filled, ~coarse & (c != 3))  # column 3 mixes 2 and 4 across the edge
    np.testing.assert_array_equal(rgb[filled], lit[filled])
    loose, _ = fill(pix, coarse, lit[coarse], nrm, _grid(h, w, tol=1.0))
    np.testing.assert_array_equal(loose, ~coarse)


@FILLS
def test_a_turned_wave_normal_is_traced(fill):
    h, w = 3, 3
    pix, coarse, lit, nrm = _all_water(h, w, _ramp)
    nrm[1 * w + 1] = W.optics.fold_above(np.array([[0.1, 0.0, 1.0]], np.float32) / np.hypot(0.1, 1.0), UP)[0]
    filled, _ = fill(pix, coarse, lit[coarse], nrm, _grid(h, w))
    np.testing.assert_array_equal(filled, ~coarse & (pix != w + 1))


@FILLS
def test_the_frames_last_row_and_column_between_the_grid_and_the_border_are_traced(fill):
    h, w = 4, 4  # even: row 3 and column 3 have no grid pixel below / right of them
    pix, coarse, lit, nrm = _all_water(h, w, _ramp)
    filled, _ = fill(pix, coarse, lit[coarse], nrm, _grid(h, w))
    r, c = np.divmod(pix, w)
    np.testing.assert_array_equal(filled, ~coarse & (r < 3) & (c < 3))


@FILLS
def test_no_grid_pixel_or_no_pixel_between_fills_nothing(fill):
    h, w = 4, 4
    pix = np.array([5, 7], np.int64)  # (1, 1), (1, 3): between grid pixels, none of them water
    filled, rgb = fill(pix, np.zeros(2, bool), np.zeros((0, 3), np.float32), np.tile(UP, (2, 1)), _grid(h, w))
    assert not filled.any() and not rgb.any()
    filled, _ = fill(pix[:0], np.zeros(0, bool), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                              _grid(h, w))
    assert filled.shape == (0,)


@FILLS
@pytest.mark.parametrize("bad", [np.nan, np.inf], ids=["nan", "inf"])
@pytest.mark.parametrize("channels", [slice(None), slice(1, 2)], ids=["all", "one"])
def test_a_non_finite_grid_radiance_is_not_spread_to_its_neighbours(fill, bad, channels):
    """Review MEDIUM 2: numba's min/max dropped a NaN from the tolerance test, so the kernel
    mixed it into the 8 pixels around; both now leave those 8 to trace their own."""
    h, w = 5, 5
    pix, coarse, lit, nrm = _all_water(h, w, lambda r, c: np.full((len(r), 3), 0.3))
    lit[2 * w + 2, channels] = bad
    filled, rgb = fill(pix, coarse, lit[coarse], nrm, _grid(h, w))
    r, c = np.divmod(pix, w)
    near = (np.abs(r - 2) <= 1) & (np.abs(c - 2) <= 1)
    np.testing.assert_array_equal(filled, ~coarse & ~near)
    assert np.isfinite(rgb).all()


@FILLS
def test_a_grid_radiance_above_one_is_not_filled_across_where_its_display_value_clips(fill):
    """Review L6: 1.5 and 5.0 both encode to display 1.0; camera fog or the AA's average would
    show what the tolerance could not see, so a corner above 1 leaves its neighbours traced."""
    h, w = 5, 5
    pix, coarse, lit, nrm = _all_water(h, w, lambda r, c: np.full((len(r), 3), 1.5))
    lit[2 * w + 2, 0] = 5.0
    filled, _ = fill(pix, coarse, lit[coarse], nrm, _grid(h, w, tol=1.0))
    assert not filled.any()


@FILLS
def test_a_mirror_ray_on_another_face_than_its_grid_neighbours_is_traced(fill):
    """Review MEDIUM 1: a thin reflected feature between grid pixels (same radiance and normal
    at the corners) is caught by the face the pixel's own mirror ray hits."""
    h, w = 5, 5
    pix, coarse, lit, nrm = _all_water(h, w, _ramp)
    faces = np.full(h * w, 7, np.int64)
    faces[1 * w + 2] = 8  # (1, 2): its mirror ray meets a pole the grid pixels (0, 2), (2, 2) miss
    faces[3 * w + 3] = -1  # (3, 3): sky between grid pixels that see a wall
    filled, _ = fill(pix, coarse, lit[coarse], nrm, _grid(h, w), faces)
    np.testing.assert_array_equal(filled, ~coarse & (pix != w + 2) & (pix != 3 * w + 3))
    faces[:] = -1  # all sky: filled as without faces
    filled, _ = fill(pix, coarse, lit[coarse], nrm, _grid(h, w), faces)
    np.testing.assert_array_equal(filled, ~coarse)


def test_the_fill_kernel_agrees_with_its_definition_on_random_water():
    rng = np.random.default_rng(3)
    h, w = 37, 53
    pix = np.sort(rng.choice(h * w, size=int(0.8 * h * w), replace=False))  # holes: dry pixels
    r, c = np.divmod(pix, w)
    coarse = (r % 2 == 0) & (c % 2 == 0)
    lit = (0.3 + 0.02 * rng.random((len(pix), 3))).astype(np.float32)
    nrm = W.optics.fold_above((UP + 0.02 * rng.normal(size=(len(pix), 3))).astype(np.float32), UP)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    lit[rng.random(len(pix)) < 0.01, rng.integers(0, 3)] = np.nan
    faces = rng.integers(-1, 2, len(pix)) * (rng.random(len(pix)) < 0.1)  # mostly face 0, some sky or 1
    grid = _grid(h, w, tol=0.01, normal_cos=0.9990)
    for f in (None, faces):
        a, rgb_a = W.coarse_fill(pix, coarse, lit[coarse], nrm, grid, f)
        b, rgb_b = R.coarse_fill(pix, coarse, lit[coarse], nrm, grid, f)
        assert 0 < a.sum() < (~coarse).sum()  # some filled, some traced
        np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(rgb_a, rgb_b, rtol=1e-6)
        assert np.isfinite(rgb_a[a]).all()


@pytest.mark.parametrize("bad", [0, 9, 1.5, True])
def test_bad_interface_scale_is_refused_naming_the_field(bad):
    with pytest.raises(ConfigError, match="flood.interface_scale"):
        gw.Flood(interface_scale=bad)


def test_bad_interface_tolerance_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match="flood.interface_tolerance"):
        gw.Flood(interface_tolerance=-0.1)


# --- frames ------------------------------------------------------------------------------------
def _render(street, cam, **kw):
    from geoweather.bench.floor import RecordingTracer
    from geoweather.render.compositor import render_frame
    from geoweather.render.tracer import Tracer

    tracer = RecordingTracer(Tracer(street, [gw.Flood(**kw).prepare(street, [cam])]))
    frame = render_frame(tracer, cam, t=0.5)
    return frame, sum(len(c[2]) for c in tracer.calls)


@pytest.fixture()
def view(street):
    return street.default_cameras(8, width=160, height=90)[2]


def test_a_coarse_frame_casts_fewer_rays_and_stays_near_the_full_rate_frame(street, view):
    full, n_full = _render(street, view)
    coarse, n_coarse = _render(street, view, interface_scale=2)
    loose, n_loose = _render(street, view, interface_scale=2, interface_tolerance=1.0)
    water = full.labels == W.WATER
    assert water.sum() > 1000
    np.testing.assert_array_equal(coarse.labels, full.labels)  # the crossings are every pixel's own
    np.testing.assert_array_equal(coarse.depth, full.depth)
    assert n_loose < n_coarse < n_full
    rel = [np.sqrt(((f.rgb - full.rgb)[water] ** 2).mean()) / np.sqrt((full.rgb[water] ** 2).mean()) for f in (coarse, loose)]
    assert 0 < rel[0] < 0.06 and rel[0] < rel[1]  # relative RMSE on water: the lobe's other sampling plus the fill
    assert np.isfinite(coarse.rgb).all()


def test_camera_under_water_renders_the_same_at_any_interface_scale(street, view):
    """A submerged camera's rays start in the water: no ray meets the surface from the air, so
    the coarse grid has nothing to do and the frame is the full-rate one bit for bit."""
    kw = dict(level_m=5.0, far_field="infinite", aa_budget=0.0)
    full, _ = _render(street, view, **kw)
    coarse, _ = _render(street, view, interface_scale=2, **kw)
    np.testing.assert_array_equal(coarse.rgb, full.rgb)


def test_a_thin_reflected_line_between_grid_pixels_is_traced_and_grid_and_dry_pixels_are_full_rate(street, view):
    """Review MEDIUM 1 at frame level: on camera 2 a bright reflected diagonal line 1 px wide
    runs between grid pixels ((53, 114), (54, 115)); radiance and normals alone filled it with
    the background (74 codes off). With the mirror-face guard no water pixel is more than 10
    codes off (what is left: texture inside one reflected face), and every grid pixel and every
    dry pixel is the full-rate frame's bit for bit (no AA: its sub-samples would mix them)."""
    from geoweather.conventions import linear_to_srgb

    full, _ = _render(street, view, aa_budget=0.0)
    coarse, _ = _render(street, view, aa_budget=0.0, interface_scale=2)
    h, w = view.height, view.width
    code = lambda f: linear_to_srgb(np.clip(f.rgb, 0, 1)).reshape(h, w, 3) * 255  # noqa: E731
    off = np.abs(code(coarse) - code(full)).max(axis=2)
    water = (full.labels == W.WATER).reshape(h, w)
    r, c = np.mgrid[:h, :w]
    keep = ~water | ((r % 2 == 0) & (c % 2 == 0))
    np.testing.assert_array_equal(coarse.rgb.reshape(h, w, 3)[keep], full.rgb.reshape(h, w, 3)[keep])
    assert off[53, 114] < 1.0 and off[54, 115] < 1.0  # the line, pixel for pixel
    assert off[water].max() <= 10.0
    assert (off[water] > 4.0).sum() <= 0.002 * water.sum()


def test_trace_through_water_refuses_a_coarse_grid_of_another_frame_size_naming_it(street, view):
    surface = gw.Flood().prepare(street, [view]).surface
    dirs = np.tile(np.array([[0.0, 0.6, -0.8]], np.float32), (6, 1))
    with pytest.raises(ValueError, match="coarse is for a 4 x 4 frame but dirs has 6 rays"):
        W.trace_through_water(None, surface, np.zeros((6, 3), np.float32), dirs, None, None, 0.0, coarse=_grid(4, 4))


def test_the_grid_shading_pass_gives_the_mirror_faces_the_probe_would_cast_for(street, view):
    """Review MEDIUM 1 (after 833398c): the grid pixels' mirror rays were cast twice, once to
    shade and once for the face guard; the fused shading pass now reports each mirror ray's face,
    and it is the face the probe finds for the same rays. The plain path leaves the array as is."""
    from geoweather.render.tracer import Tracer

    layer = gw.Flood().prepare(street, [view])
    tracer = Tracer(street, [layer])
    surface = layer.surface
    h, w = 6, 8
    n = surface.level_plane.normal
    lo, hi = np.asarray(street.bounds[0], float), np.asarray(street.bounds[1], float)
    y, x = np.mgrid[:h, :w]
    p = np.stack([lo[0] + (hi[0] - lo[0]) * (0.2 + 0.6 * x.ravel() / w), lo[1] + (hi[1] - lo[1]) * (0.2 + 0.6 * y.ravel() / h),
                  np.zeros(h * w)], 1)
    p[:, 2] = (surface.level_plane.offset - p[:, :2] @ n[:2]) / n[2]  # on the mean plane
    d = np.tile(np.array([[0.3, 0.5, -0.8]]) / np.linalg.norm([0.3, 0.5, -0.8]), (h * w, 1))
    p, d, nrm = (np.asarray(a, np.float32) for a in (p, d, np.tile(n, (h * w, 1))))
    faces = np.full(h * w, -3, np.int64)
    W.shade_from_above(tracer, surface, p, d, nrm, interleave=W.Interleave.image(h, w, 2), mirror_face=faces)
    np.testing.assert_array_equal(faces, W._mirror_faces(tracer, surface, p, d, nrm))
    assert (faces >= 0).any()  # the mirror rays meet the street's buildings, not only the sky
    untouched = np.full(h * w, -3, np.int64)
    W.shade_from_above(tracer, surface, p, d, nrm, fused=False, mirror_face=untouched)
    assert (untouched == -3).all()


@pytest.mark.parametrize("scale", [2, 3])
@pytest.mark.parametrize("size", [(1, 1), (3, 5), (33, 17)], ids=["1x1", "3x5", "33x17"])
def test_tiny_and_odd_frames_at_a_coarse_scale_render_finite_with_the_full_rate_labels(street, size, scale):
    """Review L2 (hard cases): a frame smaller than the grid step, odd sizes whose last row and
    column are off the grid, and scale 3's weights at frame level."""
    w, h = size
    cam = street.default_cameras(8, width=w, height=h)[2]
    full, _ = _render(street, cam, aa_budget=0.0)
    coarse, _ = _render(street, cam, aa_budget=0.0, interface_scale=scale)
    assert coarse.rgb.shape == full.rgb.shape and np.isfinite(coarse.rgb).all()
    np.testing.assert_array_equal(coarse.labels, full.labels)
    water = full.labels == W.WATER
    if size == (33, 17):  # it shows water (297 pixels): near the full-rate frame there
        assert water.sum() > 200 and np.abs(coarse.rgb - full.rgb)[water].max() < 0.1
