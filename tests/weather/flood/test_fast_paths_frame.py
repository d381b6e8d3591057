"""A frame through the flood's and the rain's compiled kernels against the same frame through
their numpy definitions, at a size and view where those kernels do real work: 4 x 4 lobe
windows (the window sources, fill-missing and combine), ripple rings the pixels resolve, and
the AA scores on water. The behaviour pins (96 x 54) reach none of this (1 x 1 windows, every
ring filtered out), so this is where a broken window offset or ring table shows."""
from __future__ import annotations

import dataclasses

import numpy as np

from geoweather.cameras import Camera


def _near_water_view(w=160, h=90):
    from data_gen.street import DIP_CENTRE

    # narrow (20 degrees): pixels fine enough for 4 x 4 lobe windows; the water 2 m ahead:
    # its 2 cm ripple rings resolved
    eye = np.array([DIP_CENTRE[0] - 2.0, DIP_CENTRE[1], 1.6])
    return Camera.look_at(eye, [DIP_CENTRE[0], DIP_CENTRE[1], 0.0], width=w, height=h, fov_y_deg=20.0)


def _render(street, cam, *, references: bool, monkeypatch):
    import geoweather as gw
    from geoweather.physics import splashes
    from geoweather.render.compositor import render_frame
    from geoweather.render.prepare import prepare
    from geoweather.weather.flood import _reference as R
    from geoweather.weather.flood import flood, water
    from geoweather.weather.precipitation import rain

    grads = []
    if references:
        def sources(il):
            return (R.interleave_window_sources(il) if il.pixel is not None else R.interleave_sources(il)).astype(water.SOURCE_DTYPE)

        def fill(il, src):
            rows, groups, filled = R.interleave_fill_missing(il, src)
            src[...] = filled
            return rows, groups

        def slopes(uv, t, seed, field, gain):
            g = splashes._ripple_slopes_points(uv, t, seed, field)
            return g if gain is None else g * np.where(gain >= splashes.RIPPLE_MIN_RESPONSE, gain, 0.0)[:, None]

        monkeypatch.setattr(water, "_interleave_sources", sources)
        monkeypatch.setattr(water, "_interleave_fill_missing", fill)
        monkeypatch.setattr(water, "_interleave_combine", R.interleave_combine)
        monkeypatch.setattr(water, "rippled_normals", R.rippled_normals)
        monkeypatch.setattr(flood, "aa_scores", R.aa_scores)
        monkeypatch.setattr(rain, "ripple_slopes_filtered", slopes)
    spy = rain.RainLayer.water_ripples

    def recorded(self, points, t, footprint_m):
        g = spy(self, points, t, footprint_m)
        grads.append(g)
        return g

    monkeypatch.setattr(rain.RainLayer, "water_ripples", recorded)
    tracer, _ = prepare(street, [gw.Flood(), gw.Rain(count=500)], [cam])
    for layer in tracer.layers:  # the exact ring sum on both sides: the profile table is tested on its own
        if getattr(layer, "ripple_field", None) is not None:
            layer.ripple_field = dataclasses.replace(layer.ripple_field, profile_samples=0)
    frame = render_frame(tracer, cam, t=0.5, seed=7)
    monkeypatch.undo()
    return frame, grads


def test_frame_through_the_kernels_equals_the_frame_through_their_definitions_at_4x4_windows(street, monkeypatch):
    import geoweather as gw
    from geoweather.weather.flood.flood import _pixel_rad, lobe_block_for

    cam = _near_water_view()
    assert lobe_block_for(gw.Flood(), _pixel_rad(cam)) == 4  # the window code runs with real windows
    fast, grads = _render(street, cam, references=False, monkeypatch=monkeypatch)
    assert any(np.abs(g).max() > 0 for g in grads)  # ripple rings reach the water's normals
    ref, _ = _render(street, cam, references=True, monkeypatch=monkeypatch)
    np.testing.assert_array_equal(fast.labels, ref.labels)
    np.testing.assert_array_equal(fast.depth, ref.depth)
    np.testing.assert_allclose(fast.rgb, ref.rgb, rtol=0, atol=1e-5)
