"""Rain and snowfall under a moving camera: energy-conserving motion blur, camera paths in
physical time, velocities and determinism, what a drop and a flake look like, rain as a
medium, splashes and ripples."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import quad

import geoweather as gw
from geoweather.api import camera_motion, prepare
from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.physics.particles import (
    MP_N0_PER_M3_MM,
    STREAK_DILATION_PX2,
    footprint_quad,
    marshall_palmer_slope,
    particle_state,
    rain_extinction_per_m,
    rain_number_flux,
    rain_terminal_velocity,
    streak_energy_scale,
    streak_shapes,
)
from geoweather.weather.precipitation.snowfall import Snowfall
from geoweather.physics.splashes import RippleField, ripple_filter, ripple_slopes, ripple_slopes_reference, splash_events
from geoweather.render.compositor import render_frame
from geoweather.raster.gaussians import Gaussians, RasterSettings, rasterize_reference
from geoweather.scene.sources import load_scene
from geoweather.weather.precipitation.rain import (
    DROP_REFLECTANCE,
    SNOW_ALBEDO,
    Rain,
    RainMedium,
    _cone_dirs,
    _fibonacci_sphere,
    drop_radiance,
    flake_radiance,
    moving_splats,
    particle_splats,
)
from geoweather.weather.precipitation._reference import moving_splats_reference, particle_splats_reference


@pytest.fixture(scope="module")
def street():
    return load_scene("synthetic:street")


@pytest.fixture(scope="module")
def roof():
    return load_scene("synthetic:box_under_roof")


# --- energy -------------------------------------------------------------------------------------
def test_the_energy_scale_is_the_rasterized_integral_ratio():
    # one faint drop (no saturation) 2 m ahead, still and moving sideways at 8 m/s: the scaled
    # streak integrates to the same sum of alpha over the image as the still one, exactly
    # (the reference rasterizer: every pixel, no cut-off), up to the image's discretisation
    cam = Camera.look_at([0, 0, 0], [0, 0, 2], width=96, height=64, fov_y_deg=60, up=(0, -1, 0))
    pos = np.array([[0.0, 0.0, 2.0]])
    r = np.array([1e-3])
    v_ref = np.array([[0.0, -6.5, 0.0]])
    e = 1 / 60
    sums = []
    for v_rel in (v_ref, v_ref - np.array([[8.0, 0.0, 0.0]])):
        sh = streak_shapes(v_rel, exposure_s=e, radius_m=r)
        o = 0.01 * streak_energy_scale(pos, v_ref, v_rel, r, exposure_s=e, w2c=cam.w2c, fx=cam.fx, fy=cam.fy)
        g = Gaussians.from_numpy(pos, sh.scales, sh.quats, o, np.ones((1, 3)))
        sums.append(float(rasterize_reference(g, cam, settings=RasterSettings(dilation_px2=STREAK_DILATION_PX2)).alpha.sum()))
    assert sums[1] == pytest.approx(sums[0], rel=0.02)
    # and both are the closed form o 2 pi sqrt(det Sigma') of the still streak
    det_b, q = footprint_quad(pos, v_ref * e, r, w2c=cam.w2c, fx=cam.fx, fy=cam.fy)
    assert sums[0] == pytest.approx(0.01 * 2 * math.pi * math.sqrt(det_b[0] * (1 + q[0])), rel=0.02)


def test_a_drop_moving_along_the_view_ray_is_neither_stretched_nor_dimmed():
    cam = Camera.look_at([0, 0, 0], [5, 0, 0], width=64, height=48)
    pos = np.array([[5.0, 0.0, 0.0]])
    scale = streak_energy_scale(pos, np.zeros((1, 3)), np.array([[-30.0, 0.0, 0.0]]), 1e-3, exposure_s=1 / 60,
                                w2c=cam.w2c, fx=cam.fx, fy=cam.fy)
    assert scale[0] == pytest.approx(1.0, abs=1e-9)


def test_a_sub_pixel_drop_is_dimmed_only_past_the_dilation():
    # a far drop whose streak is well under a pixel keeps nearly all its opacity
    cam = Camera.look_at([0, 0, 0], [0, 30, 0], width=64, height=48)
    pos = np.array([[0.0, 30.0, 0.0]])
    s = streak_energy_scale(pos, np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), 1e-3, exposure_s=1 / 60,
                            w2c=cam.w2c, fx=cam.fx, fy=cam.fy)
    assert 0.99 < s[0] < 1.0


def _energy(scene, cfg, speeds, *, w=320, h=180, depth_step=None):
    cam = scene.default_cameras(1, width=w, height=h, t0=1.0)[0]
    fwd = np.asarray(cam.velocity_m_s) / np.linalg.norm(cam.velocity_m_s)
    tr, _ = prepare(scene, [cfg], [cam])
    if depth_step is not None:
        layer = tr.layers[0]
        layer.look = dataclasses.replace(layer.look, depth_step=depth_step)
    clear = render_frame(prepare(scene, [], [cam])[0], cam, t=1.0).rgb
    out = []
    for v in speeds:
        f = render_frame(tr, cam, t=1.0, camera_velocity=tuple(v * fwd))
        out.append((float(f.masks["particles"].mean()), float(np.abs(f.rgb - clear).mean())))
    return np.array(out)


@pytest.mark.parametrize("cfg", [Rain(medium=False), Rain.weathercity(), Snowfall()], ids=["rain", "weathercity", "snowfall"])
def test_particle_energy_is_the_same_at_camera_speeds_0_to_70_m_s(street, cfg):
    # masks["particles"] and mean |weather - clear| at 0, 10, 30, 70 m/s along the drive:
    # the target is 20 % of the still camera's (before: the mask went 0.105 -> 0.66 at
    # 73 m/s). Measured (320x180, streaks cut into pieces): mask within 0.7 %, |diff| within
    # 3.6 %; with single centred streaks the mask was +22 / +24 / +26 % at 70 m/s
    # (test_single_centred_streaks_gain_energy_toward_the_camera).
    e = _energy(street, cfg, (0.0, 10.0, 30.0, 70.0))
    assert e[0, 0] > 0.02
    np.testing.assert_allclose(e[1:, 0], e[0, 0], rtol=0.05)
    np.testing.assert_allclose(e[1:, 1], e[0, 1], rtol=0.05)


def test_single_centred_streaks_gain_energy_toward_the_camera(street):
    """Why streaks are cut (`streak_pieces`): one Gaussian centred on the particle and straight
    along the Jacobian at its mean misplaces a motion toward the camera; at 70 m/s snowfall's
    mask grows by a quarter at 320x180 (by 86 % at 640x360). A hard case of its own, so that the
    pieces' test above cannot pass for a reason other than the cut."""
    e = _energy(street, Snowfall(), (0.0, 70.0), depth_step=1e9)
    assert e[1, 0] > 1.2 * e[0, 0] and e[1, 1] > 1.2 * e[0, 1]


# --- camera paths in physical time ----------------------------------------------------------------
def test_the_frame_at_one_second_is_the_same_camera_for_24_and_240_frames(street):
    a = street.default_cameras(24, width=64, height=36, fps=12.0)[12]
    b = street.default_cameras(240, width=64, height=36, fps=120.0)[120]
    assert a.time_s == b.time_s == 1.0
    np.testing.assert_allclose(a.c2w, b.c2w, atol=1e-12)
    assert a.velocity_m_s == pytest.approx(b.velocity_m_s)
    # the street's drive at its stated 10 m/s (the weave adds a little sideways motion)
    assert np.linalg.norm(a.velocity_m_s) == pytest.approx(10.0, rel=0.01)
    # and n frames cover n / fps seconds: 24 frames at 24 fps drive 9.6 m, not the whole street
    cams = street.default_cameras(24, width=64, height=36)
    assert cams[-1].origin[0] - cams[0].origin[0] == pytest.approx(10.0 * 23 / 24, rel=1e-6)


def test_an_orbit_turns_at_its_stated_angular_speed(roof):
    cams = roof.default_cameras(2, width=32, height=24, fps=1.0)  # 8 m radius, 10 deg/s
    a0, a1 = (math.atan2(c.origin[1], c.origin[0]) for c in cams)
    assert math.degrees(a1 - a0) == pytest.approx(10.0, rel=1e-9)
    assert np.linalg.norm(cams[0].velocity_m_s) == pytest.approx(8.0 * math.radians(10.0), rel=1e-6)


def test_velocity_comes_from_timestamps_per_camera_time_or_an_override():
    cams = [Camera.look_at([2.0 * i, 0, 1.5], [2.0 * i + 10, 0, 1.5], width=8, height=6) for i in range(3)]
    np.testing.assert_allclose(camera_motion(cams, fps=5.0).velocities, [[10.0, 0, 0]] * 3)
    timed = [Camera.look_at(c.origin, c.origin + [10, 0, 0], width=8, height=6, time_s=t)
             for c, t in zip(cams, (0.0, 0.5, 1.5))]
    m = camera_motion(timed, fps=99.0)
    assert m.times == [0.0, 0.5, 1.5] and m.sources == ["timestamps"] * 3
    np.testing.assert_allclose(np.array(m.velocities)[[0, 2], 0], [4.0, 2.0])
    o = camera_motion(cams, fps=5.0, camera_velocity=(0.0, 1.0, 0.0))
    assert o.velocities == [(0.0, 1.0, 0.0)] * 3 and o.sources == ["override"] * 3
    assert camera_motion(cams[:1], fps=5.0).velocities == [(0.0, 0.0, 0.0)]
    with pytest.raises(ConfigError, match="camera_velocity"):
        camera_motion(cams, camera_velocity=(1.0, 2.0))


def test_cameras_implying_more_than_70_m_s_warn_in_one_line(street, capsys):
    cams = street.path().spread(3, width=16, height=9)  # 35 m apart, at 24 fps: 840 m/s
    cams = [Camera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, c.c2w) for c in cams]  # no time, no velocity
    m = camera_motion(cams, fps=24.0)
    assert m.warning is not None and "m/s" in m.warning and "\n" not in m.warning
    gw.simulate(street, [], cams, resolution=(16, 9), progress=False)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0]
    assert camera_motion(street.default_cameras(3, width=16, height=9), fps=24.0).warning is None


def test_the_manifest_states_times_velocities_and_the_path(street, tmp_path):
    import json

    gw.simulate(street, [], n_frames=2, resolution=(16, 9), out=tmp_path / "run", video=False, progress=False)
    man = json.loads((tmp_path / "run" / "manifest.json").read_text())
    motion = man["rendered"]["camera_motion"]
    assert motion["velocity_source"] == ["path"] and motion["path"]["kind"] == "drive"
    assert motion["path"]["speed_m_s"] == 10.0 and motion["max_speed_m_s"] == pytest.approx(10.0, rel=0.01)
    cams = man["config"]["cameras"]
    assert cams[1]["time_s"] == pytest.approx(1 / 24) and len(cams[1]["velocity_m_s"]) == 3


# --- determinism -----------------------------------------------------------------------------------
@pytest.mark.parametrize("weather", [Rain(rate_mm_h=20.0), Snowfall(count=4000)], ids=["rain", "snowfall"])
def test_a_frame_rendered_alone_equals_the_same_frame_in_its_sequence(street, weather):
    # the default path's cameras carry their time and velocity: simulate([cams[2]]) is frame 2
    kw = dict(resolution=(64, 36), progress=False, seed=4)
    seq = gw.simulate(street, [weather], n_frames=4, **kw)
    cams = street.default_cameras(4, width=64, height=36)
    alone = gw.simulate(street, [weather], cameras=[cams[2]], **kw)[0]
    np.testing.assert_array_equal(alone.rgb, seq[2].rgb)
    assert alone.t == seq[2].t
    assert seq[2].masks["particles"].mean() > 0.01
    assert not np.array_equal(seq[1].rgb, seq[2].rgb)


# --- what a drop and a flake look like -----------------------------------------------------------------
def test_a_drop_in_an_empty_scene_shows_the_sky_of_its_cone():
    scene = load_scene("synthetic:empty")
    cam = Camera.look_at([0, 0, 1.5], [10, 0, 1.0], width=16, height=12)
    tr, _ = prepare(scene, [], [cam])
    fwd = cam.forward
    refr = scene.sky.radiance(_cone_dirs(fwd, 82.5, 24).astype(np.float32), scene.up).mean(0)
    refl = scene.sky.radiance(_fibonacci_sphere(12).astype(np.float32), scene.up).mean(0)
    np.testing.assert_allclose(drop_radiance(tr, cam), (1 - DROP_REFLECTANCE) * refr + DROP_REFLECTANCE * refl, rtol=1e-5)


def test_a_drop_is_brighter_than_the_street_behind_it(street):
    cam = street.default_cameras(1, width=64, height=36, t0=1.0)[0]
    tr, _ = prepare(street, [], [cam])
    f = render_frame(tr, cam)
    lum = lambda c: c @ np.array([0.2126, 0.7152, 0.0722])
    ground = f.labels == gw.LABELS["road"]
    assert ground.mean() > 0.2
    assert lum(drop_radiance(tr, cam)) > 1.2 * lum(f.rgb[ground]).mean()


def test_a_flake_against_the_sun_takes_only_sky_light():
    sky = gw.load_scene("synthetic:empty").sky
    sun = np.asarray(sky.sun.dir, np.float64)
    up = np.array([0.0, 0.0, 1.0])
    amb = 0.5 * (0.5 * (np.asarray(sky.zenith) + np.asarray(sky.horizon))) + 0.5 * np.asarray(sky.ground)
    p = np.zeros((2, 3))
    eyes = (10 * sun, -10 * sun)  # sun behind the camera (full phase), then in front (new)
    full = flake_radiance(p[:1], eyes[0], sky, up)[0]
    new = flake_radiance(p[:1], eyes[1], sky, up)[0]
    np.testing.assert_allclose(full, SNOW_ALBEDO * (2 / 3 * np.asarray(sky.sun.irradiance) + amb), rtol=1e-5)
    np.testing.assert_allclose(new, SNOW_ALBEDO * amb, rtol=1e-5, atol=1e-7)


# --- rain as a medium --------------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [0.5, 5.0, 20.0, 50.0, 150.0])
def test_rain_extinction_is_the_integral_of_the_drops_cross_sections(rate):
    lam = marshall_palmer_slope(rate)  # 1/mm
    # sigma = int Q pi (D/2)^2 N(D) dD with D in mm: N in m^-3 mm^-1, area in m^2
    ref, _ = quad(lambda d: 2.0 * math.pi * (d * 5e-4) ** 2 * MP_N0_PER_M3_MM * math.exp(-lam * d), 0.0, 6.0)
    assert rain_extinction_per_m(rate) == pytest.approx(ref, rel=1e-9)
    part, _ = quad(lambda d: 2.0 * math.pi * (d * 5e-4) ** 2 * MP_N0_PER_M3_MM * math.exp(-lam * d), 1.5, 6.0)
    assert rain_extinction_per_m(rate, d_min_mm=1.5) == pytest.approx(part, rel=1e-9)


def test_rain_extinction_against_the_empirical_relation_and_visibility():
    for rate in (5.0, 20.0, 50.0):
        empirical = 1.076 * rate**0.67 / (10 * math.log10(math.e)) / 1000  # dB/km -> 1/m
        assert 1.2 < rain_extinction_per_m(rate) / empirical < 1.4
    assert 3.912 / rain_extinction_per_m(50.0) == pytest.approx(914, rel=0.01)  # a downpour: 0.9 km
    assert rain_extinction_per_m(0.0) == 0.0


def test_the_rain_medium_is_beer_lambert_in_the_frame(street):
    cam = street.default_cameras(1, width=48, height=27, t0=1.0)[0]
    rain = Rain(rate_mm_h=50.0, splashes=False, ripples=False, wetness=0.0, puddles=0.0, count=0)
    # count 0: no falling rain, no medium; the medium alone, as a layer, on the same frame
    layer = Rain(rate_mm_h=50.0).prepare(street, [cam])
    tr, _ = prepare(street, [rain], [cam])
    clear = render_frame(tr, cam)
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    dist = clear.depth.reshape(-1)
    med = layer.medium
    out = med.attenuate(clear.rgb.reshape(-1, 3), np.broadcast_to(o, d.shape), d, dist)
    # closed form of the layer: the segment ends at the hit, at far_m, or where it crosses the
    # cloud base going up (the camera is inside the rain, far below the base)
    oz = float(np.asarray(o).reshape(-1, 3)[0, 2])
    assert oz < med.top_m
    with np.errstate(divide="ignore"):
        to_base = np.where(d[:, 2] > 0, (med.top_m - oz) / d[:, 2], np.inf)
    length = np.minimum(np.minimum(dist, med.far_m), to_base)
    t = np.exp(-med.sigma * length)[:, None]
    np.testing.assert_allclose(out, clear.rgb.reshape(-1, 3) * t + med.color * (1 - t), rtol=1e-5, atol=1e-6)
    sky = ~np.isfinite(dist)
    # the sky is seen through a finite length of rain (at 50 mm/h the horizon is grey: 5 km at a
    # visibility of ~0.9 km), not through an infinite one
    assert sky.any() and (length[sky] <= med.far_m).all()
    assert med.sigma == pytest.approx(rain_extinction_per_m(50.0))
    assert rain.prepare(street, [cam]).medium is None


@pytest.mark.parametrize("weather", [Rain(), Snowfall()])
def test_particle_splats_equal_their_numpy_definition(street, weather):
    """The one-pass culling (near plane, shelter, view) and the fused streaks against the numpy
    steps, for a still and a fast camera."""
    cams = street.default_cameras(3, width=160, height=90, t0=1.0)
    layer = weather.prepare(street, cams)
    for cam in cams:
        for v in ((0.0, 0.0, 0.0), tuple(3.0 * np.asarray(cam.velocity_m_s))):
            kw = dict(box=layer.box_for(cam), look=layer.look, fall_map=layer.fall_map, camera_velocity=v)
            a, ca = particle_splats(layer.pop, cam.time_s, cam, **kw)
            b, cb = particle_splats_reference(layer.pop, cam.time_s, cam, **kw)
            assert ca == cb and ca["sheltered"] > 0 and 0 < ca["in_view"] < ca["in_front"]
            np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.opacity, b.opacity, rtol=1e-6)
            np.testing.assert_allclose(a.scales, b.scales, rtol=1e-9)
    # no fall map (an empty scene): nothing is sheltered
    kw["fall_map"] = None
    (a, ca), (b, cb) = (f(layer.pop, cam.time_s, cam, **kw) for f in (particle_splats, particle_splats_reference))
    assert ca == cb and ca["sheltered"] == 0
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-9)


@pytest.mark.parametrize("speed", [0.0, 30.0, 70.0])
def test_moving_splats_pieces_equal_their_numpy_definition(street, speed):
    cam = street.default_cameras(1, width=160, height=90, t0=1.0)[0]
    layer = Snowfall().prepare(street, [cam])
    st = particle_state(layer.pop, 1.0, layer.box_for(cam))
    w2c = np.linalg.inv(cam.c2w)
    cv = tuple(speed * np.asarray(cam.velocity_m_s) / np.linalg.norm(cam.velocity_m_s))
    colors = np.random.default_rng(0).random((len(layer.pop), 3)).astype(np.float32)
    kw = dict(w2c=w2c, look=layer.look, camera_velocity=cv, color=colors)
    a = moving_splats(st.positions, st.velocities, layer.pop.diameter_mm * 5e-4, cam, **kw)
    b = moving_splats_reference(st.positions, st.velocities, layer.pop.diameter_mm * 5e-4, cam, **kw)
    assert (len(a) > len(layer.pop)) == (speed > 0)  # a moving camera cuts the nearest flakes' streaks
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_allclose(a.scales, b.scales, rtol=1e-9)
    np.testing.assert_allclose(a.opacity, b.opacity, rtol=1e-6)


def test_the_rain_medium_kernel_equals_its_numpy_definition(street):
    cam = street.default_cameras(1, width=48, height=27, t0=1.0)[0]
    med = Rain(rate_mm_h=50.0).prepare(street, [cam]).medium
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    rgb = np.random.default_rng(1).random((len(d), 3), dtype=np.float32)
    dist = np.where(np.arange(len(d)) % 5 == 0, np.inf, 3.0 + np.arange(len(d)) % 97)
    for origins in (np.broadcast_to(o, d.shape), np.asarray(o, np.float32) + np.zeros_like(d)):  # one origin; one a ray
        np.testing.assert_allclose(med.attenuate(rgb, origins, d, dist), med.attenuate_reference(rgb, origins, d, dist),
                                   rtol=0, atol=1e-6)


def test_sky_is_continuous_as_the_rain_rate_goes_to_zero(street):
    cam = street.default_cameras(1, width=48, height=27, t0=1.0)[0]
    medium = RainMedium(rain_extinction_per_m(1e-6), np.array([0.2, 0.2, 0.2], np.float32))
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    sky_rgb = np.full((len(d), 3), 0.6, np.float32)
    out = medium.attenuate(sky_rgb, np.broadcast_to(o, d.shape), d, np.full(len(d), np.inf))
    # the change is bounded by the optical depth of the longest segment (far_m): no jump at 0
    bound = -np.expm1(-medium.sigma * medium.far_m) * (0.6 - 0.2) + 1e-7
    assert medium.sigma * medium.far_m < 1e-3
    assert np.abs(out - sky_rgb).max() <= bound


# --- splashes and ripples -------------------------------------------------------------------------------
def test_splashes_are_a_pure_function_of_seed_and_time():
    kw = dict(n_sites=500, lo=(-3.0, 2.0), size=(14.0, 14.0), life_s=0.05, n_uniforms=4)
    a = splash_events(7, 1.234, **kw)
    splash_events(7, 0.5, **kw)  # another time in between changes nothing
    b = splash_events(7, 1.234, **kw)
    np.testing.assert_array_equal(a.uv, b.uv)
    np.testing.assert_array_equal(a.age, b.age)
    assert (a.age >= 0).all() and (a.age < 0.05).all()
    assert (a.uv >= [-3.0, 2.0]).all() and (a.uv < [11.0, 16.0]).all()
    c = splash_events(7, 1.234 + 0.05, **kw)  # one lifetime later every site has moved on
    assert not np.isclose(a.uv, c.uv).all(axis=1).any()
    assert not np.array_equal(splash_events(8, 1.234, **kw).uv, a.uv)


def test_splash_sites_follow_the_impact_rate(street):
    layer = Rain(rate_mm_h=5.0).prepare(street, [])
    flux = rain_number_flux(5.0, d_min_mm=1.5)
    ref, _ = quad(lambda d: MP_N0_PER_M3_MM * math.exp(-marshall_palmer_slope(5.0) * d) * rain_terminal_velocity(d), 1.5, 6.0)
    assert flux == pytest.approx(ref, rel=1e-4)
    assert layer.splash_sites == round(flux * 14 * 14 * 0.05)


def test_splashes_land_on_surfaces_the_rain_reaches(roof):
    layer = Rain(rate_mm_h=20.0).prepare(roof, [], seed=1)
    cam = Camera.look_at([0.0, -6.0, 3.0], [0.0, 0.0, 0.0], width=32, height=24)
    from geoweather.weather.precipitation.rain import splash_splats

    s = splash_splats(1, 0.7, cam, n_sites=layer.splash_sites, box=layer.box_for(cam), fall_map=layer.fall_map,
                      look=layer.look, camera_velocity=(0, 0, 0), color=(1, 1, 1), w2c=cam.w2c)
    crowns = s.positions[: len(s.positions) // 3]
    assert len(crowns) > 100
    # nothing splashes under the 4.4 m roof (its top is at 2.7 m): crowns are on the roof or outside
    under = (np.abs(crowns[:, :2]).max(1) < 2.0) & (crowns[:, 2] < 2.5)
    assert not under.any()
    assert (np.abs(crowns[:, 2] - 2.7) < 0.02).sum() > 0  # some land on the roof


def test_ripples_are_pointwise_and_vanish_where_no_ring_is():
    f = RippleField(slots=2)
    uv = np.random.default_rng(0).uniform(-1, 1, (3000, 2))
    g = ripple_slopes(uv, 0.9, 3, f)
    np.testing.assert_array_equal(ripple_slopes(uv[:100], 0.9, 3, f), g[:100])
    assert 0.2 < (np.abs(g).sum(1) > 1e-3).mean() < 0.9  # rings cover part of the water
    assert np.abs(g).max() < 9 * f.slots * f.slope * 1.5


def _profile_bound(f):
    """The interpolated profile's max slope error: linear interpolation errs by at most h^2/8 of
    the profile's second derivative (about k^2 times its peak, the ring's slope), over at most
    9 cells' slots rings."""
    k = 2 * np.pi / f.wavelength_m
    h = 6 * f.wavelength_m / (f.profile_samples - 1)
    return 9 * f.slots * f.slope * 1.5 * (k * h) ** 2 / 8


@pytest.mark.parametrize("samples", [0, RippleField().profile_samples])
@pytest.mark.parametrize("slots", [1, 4])
@pytest.mark.parametrize("t", [0.0, 0.9, -2.7, 1e4])
def test_ripple_kernel_equals_its_numpy_definition(slots, t, samples):
    """Exact (profile_samples 0) to rounding; the tabulated profile (the default) within its
    interpolation bound."""
    rng = np.random.default_rng(1)
    f = RippleField(slots=slots, profile_samples=samples)
    atol = 1e-12 if samples == 0 else _profile_bound(f)
    for uv, footprint in ((rng.uniform(-2, 2, (2000, 2)), None),  # dense: the rings' table
                          (rng.uniform(-2, 2, (2000, 2)), rng.uniform(0.0, 0.05, 2000)),  # filtered
                          (rng.uniform(-500, 500, (40, 2)), None),  # sparse over a wide box: per point
                          # clusters far apart (the anti-aliasing's sub-samples): a table of only the cells read
                          (np.concatenate([rng.uniform(-0.2, 0.2, (300, 2)) + c for c in ((-3, -2), (2, 3), (3, -3))]),
                           None)):
        np.testing.assert_allclose(ripple_slopes(uv, t, 3, f, footprint), ripple_slopes_reference(uv, t, 3, f, footprint),
                                   rtol=0, atol=atol)


def test_ripple_profile_table_converges_to_the_exact_rings():
    """The tabulated profile's error falls as samples^-2 (linear interpolation): 4x the samples,
    about 16x less error; the default's error is far below the ripples' own slopes."""
    uv = np.random.default_rng(4).uniform(-1, 1, (4000, 2))
    exact = ripple_slopes_reference(uv, 0.9, 3, RippleField(slots=3))
    err = [np.abs(ripple_slopes(uv, 0.9, 3, RippleField(slots=3, profile_samples=n)) - exact).max() for n in (256, 1024, 4096)]
    assert err[0] > 10 * err[1] > 100 * err[2] > 0
    assert err[2] < 1e-4 * np.abs(exact).max()


def test_ripple_profile_default_bends_normals_under_its_stated_bound_where_four_slots_overlap_unfiltered():
    """The default table's stated bound (`RippleField.profile_samples`: ~1.4e-4 degrees where
    4 slots' rings overlap, no footprint, as on a puddle): the normal's angle to the exact rings'
    over dense points, at t = 0 (rings just born), mid-life and far on, stays under 2e-4 degrees;
    one more ring's worth (8.5e-5) would pass it."""
    uv = np.random.default_rng(5).uniform(-1, 1, (200_000, 2))

    def normal(g):
        return np.concatenate([-g, np.ones((len(g), 1))], 1)

    for t in (0.0, 0.5, 0.9, 1e4):
        a = normal(ripple_slopes(uv, t, 3, RippleField(slots=4)))
        b = normal(ripple_slopes(uv, t, 3, RippleField(slots=4, profile_samples=0)))
        angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1)))
        assert 1e-5 < angle.max() < 2e-4


def test_ripple_profile_of_one_sample_is_refused():
    with pytest.raises(ValueError, match="profile_samples"):
        RippleField(profile_samples=1)


@pytest.mark.parametrize("field, value", [("profile_samples", 1), ("profile_samples", -2), ("profile_samples", 4096.0),
                                          ("profile_samples", True), ("profile_samples", 2**31),
                                          ("wavelength_m", 0.0), ("wavelength_m", -0.02), ("wavelength_m", math.nan)])
def test_ripple_field_of_a_bad_profile_or_wavelength_is_a_config_error_naming_the_field(field, value):
    """A float or bool table size (it failed at render time in np.linspace), one of 2^31 (a 16 GB
    table in the cache), a wavelength <= 0 (a NaN table): refused up front, naming the field."""
    with pytest.raises(ConfigError, match=f"ripples.{field}"):
        RippleField(**{field: value})


@pytest.mark.parametrize("value", [1, -2, 4096.5, True, 2**31, "4096"])
def test_rain_ripple_profile_samples_out_of_range_is_a_config_error_naming_the_field(value):
    """As `RippleField`'s (a config's integral float, 4096.0 from a TOML, is its integer)."""
    with pytest.raises(ConfigError, match="rain.ripple_profile_samples"):
        Rain(ripple_profile_samples=value)
    assert Rain(ripple_profile_samples=4096.0).ripple_profile_samples == 4096


def test_ripple_field_profile_bounds_are_accepted():
    assert RippleField(profile_samples=np.int64(2)).profile_samples == 2
    assert type(RippleField(profile_samples=np.int64(2)).profile_samples) is int
    assert RippleField(profile_samples=2**20).profile_samples == 2**20
    assert RippleField(profile_samples=0).profile_samples == 0


def test_rain_ripple_profile_samples_zero_renders_the_exact_rings_and_the_manifest_says_so(street):
    """Rain(ripple_profile_samples=0) renders the puddles' rings exactly (the reference of the
    default's table), within a pixel's nothing of the default; describe() records the table."""
    from data_gen.street import DIP_CENTRE

    eye = np.array([DIP_CENTRE[0] - 6.0, DIP_CENTRE[1], 1.6])
    cam = Camera.look_at(eye, [DIP_CENTRE[0], DIP_CENTRE[1], 0.0], width=96, height=54)
    kw = dict(rate_mm_h=20.0, count=500, medium=False, splashes=False)
    frames, layers = {}, {}
    for n in (0, RippleField().profile_samples):
        tr, _ = prepare(street, [Rain(ripple_profile_samples=n, **kw)], [cam])
        layers[n] = tr.layers[0]
        frames[n] = render_frame(tr, cam, t=0.4).rgb
    calm = render_frame(prepare(street, [Rain(ripples=False, **kw)], [cam])[0], cam, t=0.4).rgb
    for n, layer in layers.items():
        assert layer.ripple_field.profile_samples == n and layer.describe()["ripples"]["profile_samples"] == n
        assert (np.abs(frames[n] - calm).max(-1) > 1e-6).mean() > 0.02  # the rings are in view
    np.testing.assert_allclose(frames[RippleField().profile_samples], frames[0], rtol=0, atol=1e-3)


def test_rings_finer_than_the_pixel_are_filtered_out():
    f = RippleField()
    gain = ripple_filter(np.array([0.0, 0.01, 0.02, 0.04, 1.0]), f)
    np.testing.assert_allclose(gain[:4], np.exp(-0.5 * (2 * np.pi / f.wavelength_m) ** 2 * np.array([0, 1, 4, 16]) * 1e-4 / 12))
    uv = np.random.default_rng(0).uniform(-1, 1, (500, 2))
    assert not ripple_slopes(uv, 0.9, 3, f, np.full(500, 0.05)).any()  # 5 cm pixels show no 2 cm rings
    np.testing.assert_array_equal(ripple_slopes(uv, 0.9, 3, f, np.zeros(500)), ripple_slopes(uv, 0.9, 3, f))


def _flood_view(street, w=240, h=135):
    from data_gen.street import DIP_CENTRE

    # looking down at the water 2 m ahead: the 2 cm rings are resolved (filtered out beyond ~5 m)
    eye = np.array([DIP_CENTRE[0] - 2.0, DIP_CENTRE[1], 1.6])
    return Camera.look_at(eye, [DIP_CENTRE[0], DIP_CENTRE[1], 0.0], width=w, height=h)


def test_rain_ripples_the_flood_water_and_only_it(street):
    """Rain and a flood together: rings from the drops tilt the water's normal where the water
    is in view (its reflections wobble), nowhere else; a pure function of (seed, t)."""
    cam = _flood_view(street)
    kw = dict(rate_mm_h=20.0, count=300, medium=False, splashes=False, puddles=0.0, wetness=0.0)
    flood = gw.Flood(level_m=0.3)
    calm = render_frame(prepare(street, [flood, Rain(ripples=False, **kw)], [cam])[0], cam, t=0.4)
    tr, _ = prepare(street, [flood, Rain(ripples=True, **kw)], [cam])
    rippled = render_frame(tr, cam, t=0.4)
    # water in either frame: the adaptive AA at the water can give a far edge pixel a water sample
    # in one frame only (row 1 of this view on an AVX-512 machine: water 0.5 rippled, 0 calm)
    water = (np.maximum(calm.masks["water"], rippled.masks["water"]).reshape(-1) > 0)
    changed = np.abs(rippled.rgb - calm.rgb).max(-1).reshape(-1) > 1e-4
    assert water.mean() > 0.5
    assert changed[water].mean() > 0.03  # rings cover part of the near water (measured 7.6 %)
    assert not changed[~water].any()
    np.testing.assert_array_equal(render_frame(tr, cam, t=0.4).rgb, rippled.rgb)
    assert np.abs(render_frame(tr, cam, t=0.55).rgb - rippled.rgb)[water.reshape(cam.height, cam.width)].max() > 1e-3


def test_sheltered_flood_water_gets_no_rings(roof):
    """Water under a roof: the fall map says the rain does not reach it, so no rings there."""
    layer = Rain(rate_mm_h=20.0).prepare(roof, [])
    xs = np.linspace(roof.bounds[0, 0], roof.bounds[1, 0], 60)
    ys = np.linspace(roof.bounds[0, 1], roof.bounds[1, 1], 60)
    grid = np.array([[x, y, 0.05] for x in xs for y in ys])
    sheltered = layer.fall_map.sheltered(grid)
    assert sheltered.any() and (~sheltered).any()
    g = layer.water_ripples(grid, 0.9, np.zeros(len(grid)))
    assert not g[sheltered].any() and np.abs(g[~sheltered]).max() > 0
    assert np.abs(g[:, 2]).max() < 1e-12  # tangent to the ground
    assert Rain(rate_mm_h=20.0, ripples=False).prepare(roof, []).water_ripples(grid, 0.9, np.zeros(len(grid))) is None


def test_ripples_change_only_the_puddles(street):
    from data_gen.street import DIP_CENTRE

    eye = np.array([DIP_CENTRE[0] - 6.0, DIP_CENTRE[1], 1.6])
    cam = Camera.look_at(eye, [DIP_CENTRE[0], DIP_CENTRE[1], 0.0], width=96, height=54)
    kw = dict(rate_mm_h=20.0, count=500, medium=False, splashes=False)
    calm = render_frame(prepare(street, [Rain(ripples=False, **kw)], [cam])[0], cam, t=0.4)
    tr, _ = prepare(street, [Rain(ripples=True, **kw)], [cam])
    rippled = render_frame(tr, cam, t=0.4)
    changed = np.abs(rippled.rgb - calm.rgb).max(-1).reshape(-1) > 1e-6
    puddle = tr.layers[0]._weights(*_primary(tr, cam)).puddle
    assert puddle.mean() > 0.05
    assert changed[puddle].mean() > 0.1  # rings cover part of the puddle
    assert not changed[~puddle].any()


def _primary(tr, cam):
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = tr.intersect(o, d)
    return hits, d, tr.labels_of(hits)


@pytest.mark.parametrize("fog", [gw.Fog(visibility_m=40.0), gw.Fog(visibility_m=30.0, height_falloff_m=3.0)],
                         ids=["homogeneous", "height-falloff"])
def test_particles_in_a_medium_composite_as_the_reference(street, fog):
    # the whole-frame affine form M(C) - (1 - a) M(0) against un-premultiply, attenuate, gather
    from geoweather.render.compositor import composite_particles, composite_particles_reference, rasterize_splats
    from geoweather.render.frame import FrameBuffers

    cam = street.default_cameras(1, width=64, height=36, t0=1.0)[0]
    tr, _ = prepare(street, [Rain(rate_mm_h=20.0, medium=True), fog], [cam])
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = tr.intersect(o, d)
    rgb = tr.shade_hits(np.broadcast_to(o, d.shape), d, hits)
    layer = tr.layers[0]
    from geoweather.weather.base import FrameContext

    ctx = FrameContext(tracer=tr, camera=cam, t=1.0, seed=0, frame_index=0, camera_velocity=cam.velocity_m_s)
    bufs = []
    for _ in range(2):
        bufs.append(FrameBuffers(h=cam.height, w=cam.width, origins=np.broadcast_to(o, d.shape), dirs=d, hits=hits,
                                 rgb=rgb.copy(), depth=hits.t.copy(), labels=tr.labels_of(hits), media_dist=hits.t.copy()))
    part = rasterize_splats(layer.particles(ctx, bufs[0]), cam, hits.t.reshape(cam.height, cam.width))
    composite_particles(tr, bufs[0], part)
    composite_particles_reference(tr, bufs[1], part)
    assert (part.alpha > 0).mean() > 0.1
    np.testing.assert_allclose(bufs[0].rgb, bufs[1].rgb, atol=2e-6)
    np.testing.assert_array_equal(bufs[0].mask("particles"), bufs[1].mask("particles"))


def test_ripple_point_with_a_nan_footprint_shows_no_ring_and_reads_no_table():
    """A NaN footprint (gain NaN) is no shown point in every pass of the kernel: it is left out of
    the rings' table and not drawn (it read a cell hundreds past the table's end), as the
    numpy definition leaves it."""
    rng = np.random.default_rng(2)
    f = RippleField()
    uv = np.concatenate([rng.uniform(-0.5, 0.5, (400, 2)), [[50.0, 50.0]]])
    footprint = np.concatenate([np.zeros(400), [np.nan]])
    got = ripple_slopes(uv, 0.4, 3, f, footprint)
    assert np.isfinite(got).all() and not got[-1].any()
    np.testing.assert_allclose(got, ripple_slopes_reference(uv, 0.4, 3, f, footprint), rtol=0, atol=_profile_bound(f))


@pytest.mark.parametrize("samples", [0, RippleField().profile_samples])
@pytest.mark.parametrize("filtered", [False, True], ids=["points", "footprint"])
def test_ripple_slopes_of_non_finite_points_are_zero_not_a_crash(samples, filtered):
    """A non-finite uv or one 2^62 cells out (its cell index would overflow int64 and the table be
    read and written out of bounds: a segfault) shows no ring in every pass, bounding box, own
    cells, table and per-point, whatever its gain: a zero row, the other points as without it,
    as the numpy definition has it. A far but valid point (1e17 m) only sends the others down
    the per-point path."""
    f = RippleField(slots=3, profile_samples=samples)
    rng = np.random.default_rng(0)
    uv = rng.uniform(-1, 1, (500, 2))
    bad = np.array([7, 8, 9, 10, 11, 12])
    uv[bad] = [[np.inf, 0.1], [0.2, -np.inf], [np.nan, 0.3], [np.nan, np.nan], [1e300, 0.0], [0.0, -2.0**62 * f.cell_m]]
    good = np.setdiff1d(np.arange(500), bad)
    footprint = np.full(500, 0.002) if filtered else None
    got = ripple_slopes(uv, 0.9, 3, f, footprint)
    assert np.isfinite(got).all() and not got[bad].any()
    alone = ripple_slopes(uv[good], 0.9, 3, f, None if footprint is None else footprint[good])
    np.testing.assert_array_equal(got[good], alone)
    assert np.abs(alone).sum(1).astype(bool).mean() > 0.2  # the rest shows rings
    atol = 1e-12 if samples == 0 else _profile_bound(f)
    np.testing.assert_allclose(got, ripple_slopes_reference(uv, 0.9, 3, f, footprint), rtol=0, atol=atol)
    far = np.concatenate([uv, [[1e17, -1e17]]])  # per point: a box 10^18 cells wide
    per_point = ripple_slopes(far, 0.9, 3, f, None if footprint is None else np.append(footprint, 0.002))
    assert np.isfinite(per_point).all() and not per_point[bad].any()
    np.testing.assert_allclose(per_point[:500], got, rtol=0, atol=atol)
