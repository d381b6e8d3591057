"""The flood layer held to the truth: mirrored scenes, Beer-Lambert in water, dry ground above
the level, basins, bad input, cameras under water, rays parallel to the water."""
import numpy as np
import pytest

import geoweather as gw
from data_gen import MeshBuilder
from geoweather.cli import main as cli_main
from geoweather.config import ConfigError, config_from_mapping
from geoweather.conventions import LABELS
from geoweather.physics import optics
from geoweather.render.compositor import render_frame
from geoweather.render.tracer import Tracer
from geoweather.rays import spawn_ray
from geoweather.scene import Scene, Sky, Sun
from geoweather.scene.appearance import MeshAppearance
from geoweather.weather.flood.water import attenuate_in_water

WATER = LABELS["water"]
LEVEL = 0.4
MIRROR = dict(level_m=LEVEL, wave_amplitude_m=0.0, lobe_sharpness=float("inf"), reflectance=1.0, aa_budget=0.0,
              reuse_frame_shading=False)  # exact shading of every reflected hit


def yard_mesh():
    """Ground at z = 0 and things that float entirely above z = LEVEL (nothing straddles it)."""
    b = MeshBuilder()
    b.add_quad((-12, -12, 0), (24, 0, 0), (0, 24, 0), "terrain", (0.25, 0.3, 0.2), nu=6, nv=6)
    b.add_box((-1, -1, 0.6), (1, 1, 1.6), "car", (0.7, 0.1, 0.1))
    b.add_box((3, -4, 0.6), (5, 4, 4.0), "building", (0.6, 0.55, 0.45))
    b.add_box((-4, 3, 0.9), (0, 5, 1.3), "building", (0.2, 0.3, 0.7))
    return b.build()


def scene_of(mesh, *, up=(0, 0, 1), sky=None, name="yard"):
    return Scene(name=name, vertices=mesh.vertices, faces=mesh.faces, face_labels=mesh.face_labels,
                 appearance=MeshAppearance(mesh.face_albedo), sky=sky or Sky(), up=np.asarray(up, float))


def mirrored_scene(mesh, level):
    """The part of the scene above the water, mirrored about z = level, lit by the mirrored sun
    under the mirrored sky: what a perfect mirror at z = level shows."""
    keep = (mesh.vertices[mesh.faces][:, :, 2] >= level - 1e-9).all(axis=1)
    v = mesh.vertices.copy()
    v[:, 2] = 2 * level - v[:, 2]
    faces = mesh.faces[keep][:, ::-1]  # mirroring flips orientation: restore outward winding
    sun = Sky().sun
    sky = Sky(sun=Sun(direction=tuple(np.array(sun.direction) * [1, 1, -1]), irradiance=sun.irradiance,
                      angular_radius_deg=sun.angular_radius_deg))
    return Scene(name="mirror", vertices=v, faces=faces, face_labels=mesh.face_labels[keep],
                 appearance=MeshAppearance(mesh.face_albedo[keep]), sky=sky, up=np.array([0, 0, -1.0]))


@pytest.fixture(scope="module")
def yard():
    return yard_mesh()


def camera(eye=(-8.0, -3.0, 2.5), target=(2.0, 1.0, LEVEL), w=64, h=48):
    return gw.Camera.look_at(eye, target, width=w, height=h, fov_y_deg=60)


def render(scene, weathers, cam, **kw):
    layers = [w.prepare(scene, [cam]) for w in weathers]
    return render_frame(Tracer(scene, layers), cam, **kw)


def interior(mask, r=2):
    """Pixels of mask (h, w) whose whole (2r+1)^2 neighbourhood is in the mask."""
    out = mask.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            out &= np.roll(np.roll(mask, dy, 0), dx, 1)
    out[:r], out[-r:], out[:, :r], out[:, -r:] = False, False, False, False
    return out


def stable_labels(labels, r=1):
    """Pixels whose label equals all their neighbours' (away from silhouettes)."""
    ok = np.ones(labels.shape, bool)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            ok &= np.roll(np.roll(labels, dy, 0), dx, 1) == labels
    return ok


# --- the mirror --------------------------------------------------------------------------------
@pytest.mark.parametrize("fog", [None, gw.Fog(visibility_m=25.0)], ids=["clear_air", "fog_on_both_segments"])
def test_calm_sharp_mirror_water_reflects_exactly_the_mirrored_scene(yard, fog):
    cam = camera()
    extra = [fog] if fog else []
    flooded = render(scene_of(yard), [gw.Flood(**MIRROR), *extra], cam)
    mirror = render(mirrored_scene(yard, LEVEL), extra, cam)
    water = flooded.labels == WATER
    assert water.mean() > 0.3
    cmp = interior(water) & stable_labels(mirror.labels)
    assert cmp.sum() > 400
    diff = np.abs(flooded.rgb - mirror.rgb)[cmp]
    assert np.median(diff) < 1e-5
    assert np.quantile(diff, 0.99) < 1e-3  # a shadow-ray boundary may flip a pixel or two
    # the water surface's depth: the distance to the plane, in closed form
    _, d = cam.rays()
    s = (cam.origin[2] - LEVEL) / -d[..., 2]
    np.testing.assert_allclose(flooded.depth[water], s[water], rtol=1e-5)
    assert flooded.masks["water"][water].min() == 1.0


def test_no_water_is_drawn_where_the_ground_is_above_the_level():
    b = MeshBuilder()
    b.add_quad((-12, -12, 0), (24, 0, 0), (0, 24, 0), "terrain", (0.3, 0.3, 0.3))
    b.add_box((-3, -3, -0.05), (3, 3, 0.8), "sidewalk", (0.5, 0.45, 0.4))  # a raised plaza
    m = b.build()
    cam = gw.Camera.look_at((-9, -9, 6), (0, 0, 0), width=48, height=36)
    dry = render(scene_of(m), [], cam)
    wet = render(scene_of(m), [gw.Flood(level_m=LEVEL, aa_budget=0.0)], cam)
    _, d = cam.rays()
    hit_z = cam.origin[2] + dry.depth * d[..., 2]
    above = np.isfinite(dry.depth) & (hit_z > LEVEL + 0.05)
    below = np.isfinite(dry.depth) & (hit_z < LEVEL - 0.05)
    assert above.sum() > 50 and below.sum() > 50
    assert not (wet.labels[above] == WATER).any()
    np.testing.assert_array_equal(wet.rgb[above], dry.rgb[above])  # untouched
    assert (wet.labels[below] == WATER).all()


def plateau_mesh():
    """Ground at 0; a plateau (top 0.8) with a sealed hollow (floor 0.2) in its middle."""
    b = MeshBuilder()

    def z(X, Y):
        plateau = (np.abs(X) < 3.0) & (np.abs(Y) < 3.0)
        hollow = (np.abs(X) < 1.5) & (np.abs(Y) < 1.5)
        return np.where(hollow, 0.2, np.where(plateau, 0.8, 0.0))

    b.add_heightfield(-10, 10, -10, 10, 80, 80, z, "terrain", (0.3, 0.3, 0.25))
    return b.build()


def test_basin_mode_leaves_a_raised_region_dry_where_the_plane_floods_it():
    m = plateau_mesh()
    cam = gw.Camera.look_at((-2.5, -2.5, 8), (0, 0, 0.3), width=64, height=48)
    scene = scene_of(m)
    plane = render(scene, [gw.Flood(level_m=LEVEL, aa_budget=0.0)], cam)
    basin = render(scene, [gw.Flood(level_m=LEVEL, mode="basin", aa_budget=0.0)], cam)
    dry = render(scene, [], cam)
    _, d = cam.rays()
    p = cam.origin + dry.depth[..., None] * d
    in_hollow = interior((np.abs(p[..., 0]) < 1.3) & (np.abs(p[..., 1]) < 1.3))
    outside = (np.abs(p[..., 0]) > 3.5) | (np.abs(p[..., 1]) > 3.5)
    assert in_hollow.sum() > 10
    assert (plane.labels[in_hollow] == WATER).all()  # the infinite plane fills the hollow
    assert not (basin.labels[in_hollow] == WATER).any()  # the flood cannot reach it
    assert (basin.labels[outside & np.isfinite(dry.depth)] == WATER).mean() > 0.95
    # a source inside the hollow makes it a pond (and only it)
    pond = render(scene, [gw.Flood(level_m=LEVEL, mode="basin", sources_xy=(0.0, 0.0), aa_budget=0.0)], cam)
    assert (pond.labels[in_hollow] == WATER).all()
    assert not (pond.labels[outside] == WATER).any()


# --- refraction and the water body (Eq. 16) --------------------------------------------------
def test_refraction_blends_the_refracted_scene_with_the_water_colour(yard):
    """R forced to 0: the pixel is t_c L + (1 - t_c) c along the refracted ray (Eq. 16)."""
    scene = scene_of(yard)
    cam = camera()
    color = (0.1, 0.3, 0.2)
    beta = 0.7
    fl = gw.Flood(level_m=LEVEL, wave_amplitude_m=0.0, reflectance=0.0, color=color, beta_c_per_m=beta, aa_budget=0.0,
                  reuse_frame_shading=False)
    layer = fl.prepare(scene, [cam])
    tracer = Tracer(scene, [layer])
    frame = render_frame(tracer, cam)
    water = frame.labels == WATER
    o, d = cam.rays()
    d = d[water]
    p = o + frame.depth[water][:, None] * d
    n = np.tile(np.float32([0, 0, 1]), (len(d), 1))
    t, _ = optics.refract(d, n, 1.33)
    hits = tracer.intersect(spawn_ray(p, n, t), t)
    assert hits.hit.mean() > 0.5  # the ground 0.4 m below; beyond its edge the water is bottomless
    lit = tracer.shade_hits(spawn_ray(p, n, t), t, hits)
    tc = np.where(hits.hit, np.exp(-beta * np.where(hits.hit, hits.t, 0)), 0.0)[:, None]
    np.testing.assert_allclose(frame.rgb[water], tc * lit + (1 - tc) * np.float32(color), atol=2e-5)
    # a huge beta is opaque water: only its colour
    muddy = render(scene, [gw.Flood(level_m=LEVEL, wave_amplitude_m=0.0, reflectance=0.0, color=color, beta_c_per_m=1e4, aa_budget=0.0)], cam)
    np.testing.assert_allclose(muddy.rgb[water], np.broadcast_to(color, (water.sum(), 3)), atol=1e-6)


@pytest.mark.parametrize("reflectance", [0.0, 1.0], ids=["refraction", "reflection"])
def test_reusing_the_frames_shading_matches_shading_every_secondary_hit(yard, reflectance):
    scene = scene_of(yard)
    cam = camera(w=96, h=72)
    common = dict(level_m=LEVEL, wave_amplitude_m=0.02, reflectance=reflectance, aa_budget=0.0)
    fog = gw.Fog(visibility_m=30.0)  # media still apply on reflected segments
    exact = render(scene, [gw.Flood(**common, reuse_frame_shading=False), fog], cam, t=0.3)
    reuse = render(scene, [gw.Flood(**common), fog], cam, t=0.3)
    water = exact.labels == WATER
    diff = np.abs(reuse.rgb - exact.rgb)[water].max(axis=1)
    assert np.median(diff) < 1e-5  # the same Lambertian radiance of the same face
    assert np.mean(diff > 0.01) < 0.03  # off by a pixel at shadow and face edges only


def test_sigma_points_and_their_interleaving_against_monte_carlo_over_the_lobe(yard):
    """Reflected radiance of every water pixel against a Monte Carlo reference over the same lobe:
    ClimateNeRF's 5 sigma points beat one mirror ray, and sharing them over 2x2 pixels costs
    ~nothing; the default stratified rule beats them at every pixel and interleaved."""
    from geoweather.weather.flood.water import Interleave, reflected_radiance

    scene = scene_of(yard)
    cam = camera(w=64, h=48)
    lam = 300.0
    layer = gw.Flood(level_m=LEVEL, wave_amplitude_m=0.01, lobe_sharpness=lam).prepare(scene, [cam])
    surface = layer.surface
    tracer = Tracer(scene, [layer])
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = tracer.intersect(o, d)
    s, in_air, nrm = surface.crossings(np.broadcast_to(o, d.shape), d, 0.2)
    idx = np.flatnonzero(in_air & (s < hits.t))
    p = (o + d[idx] * s[idx, None]).astype(np.float32)
    n = nrm[idx]
    np.testing.assert_allclose(n, surface.normals_at(p, 0.2), atol=1e-4)  # the kernel's gradient
    up = surface.level_plane.normal
    mirror = optics.fold_above(optics.reflect(d[idx], n), up)
    k = 512
    dirs = optics.sample_sg(mirror, lam, k, np.random.default_rng(0), up).reshape(-1, 3)
    mc, _ = tracer.radiance(np.repeat(spawn_ray(p, n, mirror), k, axis=0), dirs)
    ref = mc.reshape(len(idx), k, 3).mean(axis=1)
    import dataclasses

    sharp = dataclasses.replace(surface, optics=dataclasses.replace(surface.optics, lobe_sharpness=float("inf")))
    err = lambda x: np.abs(x - ref).mean()  # noqa: E731
    il = Interleave.image(cam.height, cam.width, window=False).take(idx)  # fixed 2 x 2 blocks
    cn5 = dataclasses.replace(surface, optics=dataclasses.replace(surface.optics, lobe_rule="climatenerf", lobe_points=5))
    e_mirror = err(reflected_radiance(tracer, sharp, p, n, mirror))
    e_cn5 = err(reflected_radiance(tracer, cn5, p, n, mirror))
    e_cn5_inter = err(reflected_radiance(tracer, cn5, p, n, mirror, interleave=il))
    e_full = err(reflected_radiance(tracer, surface, p, n, mirror))  # the default: 17 stratified points
    e_inter = err(reflected_radiance(tracer, surface, p, n, mirror, interleave=il))
    assert e_cn5 < 0.7 * e_mirror
    assert e_cn5_inter < 1.2 * e_cn5  # ClimateNeRF's centre (weight 1/2) is each pixel's own ray
    assert e_full < 0.6 * e_cn5
    # Interleaved, shared points come from surface points a pixel away: at 64 x 48 a pixel is ten
    # times the demo's and that dominates both rules' error (measured 0.0125 and 0.0127 here,
    # against 0.0035 for the stratified rule at every pixel); at 640 x 360 the stratified rule
    # interleaved is 2.6x better than ClimateNeRF's (`geoweather bench --only flood`).
    assert e_inter < 1.1 * e_cn5_inter


@pytest.mark.parametrize("lobe,reflectance,reuse,fog,block", [
    (300.0, None, True, False, 2), (300.0, None, False, True, 2), (300.0, 0.3, True, True, 2),
    (300.0, 1.0, False, False, 2), (float("inf"), None, True, False, 2), (float("inf"), 1.0, False, True, 2),
    (300.0, None, True, True, 4), (300.0, None, False, False, 1)],
    ids=["interleaved", "interleaved_exact_shading_fog", "forced_R_fog", "forced_mirror_R1", "sharp_lobe", "sharp_mirror_fog",
         "interleaved_4x4_fog", "blocks_1x1"])
def test_fused_shading_from_above_matches_the_plain_path(yard, lobe, reflectance, reuse, fog, block):
    """The fused path (one batch of mirror, side and refracted rays, fused kernels) against the
    plain one (separate reflection and refraction, numpy glue): the same rays, the same value."""
    from geoweather.weather.flood.water import Interleave, ScreenCache, shade_from_above

    scene = scene_of(yard)
    cam = camera(w=64, h=48)
    weathers = [gw.Flood(level_m=LEVEL, wave_amplitude_m=0.01, lobe_sharpness=lobe, reflectance=reflectance)]
    weathers += [gw.Fog(visibility_m=30.0)] if fog else []
    layers = [w.prepare(scene, [cam]) for w in weathers]
    surface = layers[0].surface
    tracer = Tracer(scene, layers)
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = tracer.intersect(o, d)
    screen = None
    if reuse:
        rgb = tracer.shade_hits(np.broadcast_to(o, d.shape), d, hits)
        screen = ScreenCache(cam, rgb, hits.point, hits.normal, hits.hit)
    x = surface.cross(o, d, hits.t, 0.2)
    idx = np.flatnonzero(x.in_air & x.meets)
    assert len(idx) > 500
    il = Interleave.image(cam.height, cam.width, block).take(idx)
    kw = dict(interleave=il, screen=screen)
    fast = shade_from_above(tracer, surface, x.point[idx], d[idx], x.normal[idx], fused=True, **kw)
    plain = shade_from_above(tracer, surface, x.point[idx], d[idx], x.normal[idx], fused=False, **kw)
    assert fast.dtype == np.float32 and np.isfinite(fast).all()
    np.testing.assert_allclose(fast, plain, rtol=1e-5, atol=1e-6)


def test_interleave_blocks_never_span_two_pixels():
    from geoweather.weather.flood.water import Interleave

    for block, k in ((2, 3), (4, 3), (4, 4), (4, 5)):
        il = Interleave.subpixels(5, k, block)
        pix = np.arange(5 * k * k) % (5 * k) // k  # k rows of 5 tiles of k x k (`contracts.SubSamples`)
        for b in np.unique(il.block):
            assert len(np.unique(pix[il.block == b])) == 1
        assert il.parity.max() < block * block
    img = Interleave.image(3, 5)
    assert np.bincount(img.block).max() == 4 and set(img.parity) == {0, 1, 2, 3}
    img = Interleave.image(9, 10, 4)
    assert np.bincount(img.block).max() == 16 and set(img.parity) == set(range(16))


def test_fresnel_mixes_reflection_and_refraction(yard):
    scene = scene_of(yard)
    cam = camera()
    common = dict(level_m=LEVEL, wave_amplitude_m=0.0, lobe_sharpness=float("inf"), aa_budget=0.0)
    mirror = render(scene, [gw.Flood(**common, reflectance=1.0)], cam)
    clear = render(scene, [gw.Flood(**common, reflectance=0.0)], cam)
    mixed = render(scene, [gw.Flood(**common)], cam)
    water = mirror.labels == WATER
    _, d = cam.rays()
    R = optics.fresnel_dielectric(-d[water][:, 2], 1.33)[:, None]
    np.testing.assert_allclose(mixed.rgb[water], R * mirror.rgb[water] + (1 - R) * clear.rgb[water], atol=2e-5)


# --- cameras under water -------------------------------------------------------------------------
def test_level_above_every_camera_renders_the_underwater_view(yard):
    """Every pixel is seen through water: L e^{-beta D} + c (1 - e^{-beta D}) of what the dry
    camera sees at distance D; no fog under water; no NaN."""
    scene = scene_of(yard)
    cam = camera()
    color, beta = (0.05, 0.2, 0.25), 0.3
    fog = gw.Fog(visibility_m=20.0)
    dry = render(scene, [], cam)
    # far_field "infinite": the surface 50 m up is met far beyond the yard's extent, where the
    # default ("scene") has no water surface to see
    under = render(scene, [gw.Flood(level_m=50.0, color=color, beta_c_per_m=beta, aa_budget=0.0, far_field="infinite"), fog], cam)
    assert np.isfinite(under.rgb).all()
    np.testing.assert_array_equal(under.masks["water"], 1.0)
    seen = np.isfinite(dry.depth) & (under.labels != WATER)
    assert seen.mean() > 0.5
    tc = np.exp(-beta * dry.depth[seen])[:, None]
    np.testing.assert_allclose(under.rgb[seen], tc * dry.rgb[seen] + (1 - tc) * np.float32(color), atol=2e-5)
    # rays up to the far-away surface see the water colour only
    surf = under.labels == WATER
    assert surf.any()
    np.testing.assert_allclose(under.rgb[surf], np.broadcast_to(color, (surf.sum(), 3)), atol=1e-5)


def test_camera_under_water_sees_total_internal_reflection_outside_snells_window(yard):
    scene = scene_of(yard)
    level = 3.0
    cam = gw.Camera.look_at((-6.0, 0.0, 2.0), (6.0, 0.0, 3.6), width=64, height=48, fov_y_deg=90)
    fl = gw.Flood(level_m=level, wave_amplitude_m=0.0, beta_c_per_m=0.0, aa_budget=0.0)
    layer = fl.prepare(scene, [cam])
    tracer = Tracer(scene, [layer])
    f = render_frame(tracer, cam)
    assert np.isfinite(f.rgb).all()
    surf = f.labels == WATER
    o, d = cam.rays()
    cos_up = d[..., 2]
    crit = np.sqrt(1 - 1 / 1.33**2)  # cos of the critical angle
    tir = surf & (cos_up < crit - 0.01)
    window = surf & (cos_up > crit + 0.01)
    assert tir.sum() > 20 and window.sum() > 20
    # outside the window: exactly the mirror of the underwater scene (clear water: beta = 0)
    dd = d[tir]
    p = o + f.depth[tir][:, None] * dd
    n = np.tile(np.float32([0, 0, 1]), (len(dd), 1))
    r = optics.reflect(dd, n)
    ro = spawn_ray(p, n, r)
    h = tracer.intersect(ro, r)
    assert h.hit.mean() > 0.5
    # (a mirrored ray that leaves the scene sees bottomless water: the water colour)
    expect = attenuate_in_water(tracer.shade_hits(ro, r, h), h.t, layer.surface.optics)
    np.testing.assert_allclose(f.rgb[tir], expect, atol=2e-5)
    # inside it the sky shows through: brighter than the mirrored ground
    assert f.rgb[window].mean() > 1.5 * f.rgb[tir].mean()
    np.testing.assert_allclose(f.depth[surf], (level - 2.0) / cos_up[surf], rtol=1e-5)


def test_ray_parallel_to_the_water_is_not_a_crash(yard):
    """A camera exactly at the water level looking along it: the horizon rows are parallel."""
    scene = scene_of(yard)
    cam = gw.Camera.look_at((-8.0, 0.0, LEVEL), (8.0, 0.0, LEVEL), width=32, height=33)
    with np.errstate(divide="raise", invalid="raise"):  # no 0/0, no inf - inf on the way
        f = render(scene, [gw.Flood(level_m=LEVEL, aa_budget=0.0)], cam)
    assert np.isfinite(f.rgb).all()
    f2 = render(scene, [gw.Flood(level_m=LEVEL, wave_amplitude_m=0.0, aa_budget=0.0)], cam)
    assert np.isfinite(f2.rgb).all()
    assert (f2.labels[20:] == WATER).any() and not (f2.labels[:16] == WATER).any()


def test_no_water_in_view_leaves_the_frame_untouched(yard):
    scene = scene_of(yard)
    cam = gw.Camera.look_at((-8.0, 0.0, 2.0), (0.0, 0.0, 30.0), width=24, height=18)  # at the sky
    a = render(scene, [], cam)
    b = render(scene, [gw.Flood(level_m=LEVEL)], cam)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert "water" not in b.masks


# --- waves and anti-aliasing -----------------------------------------------------------------
def test_waves_render_deterministically_and_animate(yard):
    scene = scene_of(yard)
    cam = camera(w=40, h=30)
    layer = gw.Flood(level_m=LEVEL, wave_amplitude_m=0.03, wave_frequency_per_m=1.5).prepare(scene, [cam], seed=3)
    tracer = Tracer(scene, [layer])
    a = render_frame(tracer, cam, t=1.0)
    b = render_frame(tracer, cam, t=1.0)
    c = render_frame(tracer, cam, t=1.3)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert np.abs(a.rgb - c.rgb).max() > 1e-3
    assert np.isfinite(a.rgb).all()


def test_adaptive_antialiasing_moves_the_frame_toward_the_8x8_reference(yard):
    scene = scene_of(yard)
    cam = camera(w=40, h=30)
    waves = dict(level_m=LEVEL, wave_amplitude_m=0.02, wave_frequency_per_m=2.0)
    ref = render(scene, [gw.Flood(**waves, aa_budget=0.0)], cam, supersample=8)
    plain = render(scene, [gw.Flood(**waves, aa_budget=0.0)], cam)
    aa = render(scene, [gw.Flood(**waves, aa_budget=0.25, aa_samples=4)], cam)
    near_water = ref.masks["water"] > 0
    err_plain = np.abs(plain.rgb - ref.rgb)[near_water].mean()
    err_aa = np.abs(aa.rgb - ref.rgb)[near_water].mean()
    assert err_aa < 0.7 * err_plain
    # water coverage becomes fractional at the edge, like the reference's
    edge = (ref.masks["water"] > 0) & (ref.masks["water"] < 1)
    assert np.abs(aa.masks["water"] - ref.masks["water"])[edge].mean() < np.abs(plain.masks["water"] - ref.masks["water"])[edge].mean()


# --- configuration ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(level_m=float("nan")), "flood.level_m"),
        (dict(level_m=float("-inf")), "flood.level_m"),
        (dict(ground_plane=(0.0, 0.0, 0.0, 1.0)), "flood.ground_plane"),
        (dict(ground_plane=(0.0, 0.0, 1.0)), "flood.ground_plane"),
        (dict(lobe_sharpness=float("nan")), "flood.lobe_sharpness"),
        (dict(lobe_sharpness=0.0), "flood.lobe_sharpness"),
        (dict(ior=0.5), "flood.ior"),
        (dict(mode="lake"), "flood.mode"),
        (dict(sources_xy=(1.0, 2.0, 3.0)), "flood.sources_xy"),
        (dict(wind_dir=(0.0, 0.0)), "flood.wind_dir"),
        (dict(color=(1.2, 0.0, 0.0)), "flood.color"),
        (dict(aa_budget=2.0), "flood.aa_budget"),
        (dict(reflectance=-0.1), "flood.reflectance"),
    ],
)
def test_bad_config_is_a_one_line_error_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError) as e:
        gw.Flood(**kwargs)
    assert str(e.value).startswith(field) and "\n" not in str(e.value)


def test_scene_with_no_ground_is_a_config_error_unless_the_plane_is_given():
    empty = MeshBuilder()
    empty.add_quad((0, 0, 0), (5, 0, 0), (0, 0, 3), "building", (0.5, 0.5, 0.5))  # a wall
    scene = scene_of(empty.build())
    with pytest.raises(ConfigError, match=r"^flood.ground_plane: .*no ground"):
        gw.Flood().prepare(scene, [])
    layer = gw.Flood(ground_plane=(0, 0, 2.0, 1.0)).prepare(scene, [])  # z = 0.5, normalised
    assert layer.surface.level_plane.offset == pytest.approx(0.5 + 0.4)


def test_basin_source_outside_the_scene_is_a_config_error():
    scene = scene_of(plateau_mesh())
    with pytest.raises(ConfigError, match=r"^flood.sources_xy: \(500, 0\) lies outside"):
        gw.Flood(mode="basin", sources_xy=(0.0, 0.0, 500.0, 0.0)).prepare(scene, [])


def test_toml_table_and_cli_flags_build_the_same_flood(capsys):
    a = config_from_mapping(gw.Flood, {"level_m": 0.7, "wind_dir": [0.0, 1.0], "lobe_sharpness": "inf", "mode": "basin"}, where="flood")
    assert a.level_m == 0.7 and a.wind_dir == (0.0, 1.0) and a.lobe_sharpness == float("inf") and a.mode == "basin"
    rc = cli_main(["simulate", "--flood-level-m", "nan", "--out", "/nonexistent/never"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "flood.level_m" in err and "\n" not in err


def test_water_ends_at_the_scene_ground_extent_unless_asked_to_reach_the_horizon(yard):
    """Hard case: a flood below the ground (level -1 m under the 24 m yard). Over the yard its
    surface is hidden under the ground; beyond the yard's edge an infinite plane still showed
    water up to the horizon. By default (far_field "scene") water stands only inside the scene's
    extent on the plane: no water pixel; "infinite" keeps the old far field, water at the horizon."""
    sc = scene_of(yard)
    cam = gw.Camera.look_at((0.0, 0.0, 2.0), (-100.0, 0.0, 1.0), width=48, height=32, fov_y_deg=40)  # away from the boxes
    low = dict(level_m=-1.0, wave_amplitude_m=0.0, aa_budget=0.0)
    bounded = render(sc, [gw.Flood(**low)], cam)
    infinite = render(sc, [gw.Flood(**low, far_field="infinite")], cam)
    assert (bounded.labels == WATER).sum() == 0
    assert (infinite.labels == WATER).sum() > 0
    # inside the extent the water is unchanged: a flood above the ground shows the same water
    up = dict(level_m=LEVEL, wave_amplitude_m=0.0, aa_budget=0.0)
    near = gw.Camera.look_at((-8.0, -3.0, 2.5), (2.0, 1.0, LEVEL), width=48, height=32, fov_y_deg=30)
    a, b = render(sc, [gw.Flood(**up)], near), render(sc, [gw.Flood(**up, far_field="infinite")], near)
    inner = interior(a.labels == WATER)  # (2x2 interleaved sigma points: away from its edge)
    assert inner.sum() > 100
    np.testing.assert_array_equal(a.rgb[inner], b.rgb[inner])


def test_far_field_is_checked():
    with pytest.raises(ConfigError, match="flood.far_field"):
        gw.Flood(far_field="everywhere")


@pytest.mark.parametrize("kw,field", [(dict(lobe_points=6), "flood.lobe_points"), (dict(lobe_points=0), "flood.lobe_points"),
                                      (dict(lobe_points=True), "flood.lobe_points"), (dict(lobe_rule="gauss"), "flood.lobe_rule"),
                                      (dict(lobe_rule="climatenerf", lobe_points=9), "flood.lobe_points"),
                                      (dict(lobe_block=0), "flood.lobe_block"), (dict(lobe_block=2.5), "flood.lobe_block"),
                                      (dict(lobe_block=True), "flood.lobe_block"),
                                      (dict(lobe_block=9), "flood.lobe_block")])
def test_bad_lobe_quadrature_names_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        gw.Flood(**kw)


def test_lobe_block_is_the_most_a_frame_takes_the_largest_side_that_divides_the_points():
    """Any documented point count loads with the default block: the frame steps down to the
    largest side whose B^2 divides lobe_points - 1 (a regression: 5, 9, 13, 25 were refused)."""
    from geoweather.weather.flood.flood import lobe_block_for

    fine = 1e-6  # pixels far finer than the lobe: only divisibility decides
    for k, b in [(5, 2), (9, 2), (13, 2), (17, 4), (25, 2), (33, 4), (37, 3)]:
        assert lobe_block_for(gw.Flood(lobe_points=k), fine) == b
    assert lobe_block_for(gw.Flood(lobe_points=17, lobe_block=3), fine) == 2
    assert lobe_block_for(gw.Flood(lobe_rule="climatenerf", lobe_points=5), fine) == 2
    assert lobe_block_for(gw.Flood.climatenerf(lobe_block=1), fine) == 1  # the preset takes a block override


def test_lobe_block_takes_the_points_it_divides_and_a_mirror_at_any_block():
    assert gw.Flood(lobe_points=13, lobe_block=2).lobe_block == 2
    assert gw.Flood(lobe_points=17, lobe_block=4).lobe_block == 4
    assert gw.Flood(lobe_points=1, lobe_block=4).lobe_block == 4  # a mirror shares nothing
    assert gw.Flood(lobe_points=9, lobe_block=1).lobe_block == 1


def test_climatenerf_preset_keeps_its_5_sigma_points():
    f = gw.Flood.climatenerf(level_m=0.3)
    assert (f.lobe_rule, f.lobe_points, f.level_m) == ("climatenerf", 5, 0.3)


def test_lobe_block_shrinks_for_pixels_coarse_against_the_lobe():
    """A block may span at most LOBE_BLOCK_MAX_SPREAD lobe widths (1 / sqrt(lambda)): the demo's
    640 x 360 pixels keep 4 x 4, 320 x 180 takes 2 x 2, 96 x 54 1 x 1 (nothing shared), and a
    mirror (no side points) keeps the configured block."""
    from geoweather.weather.flood.flood import LOBE_BLOCK_MAX_SPREAD, lobe_block_for

    f = gw.Flood()  # lambda 1000: a lobe width of 0.0316 rad
    width = 1.0 / np.sqrt(f.lobe_sharpness)
    assert lobe_block_for(f, 0.0029) == 4  # the street's 640 x 360 camera
    assert lobe_block_for(f, 0.0058) == 2  # 320 x 180
    assert lobe_block_for(f, 0.0193) == 1  # 96 x 54
    for px in np.geomspace(1e-4, 0.1, 25):
        b = lobe_block_for(f, px)
        assert b == 1 or b * px <= LOBE_BLOCK_MAX_SPREAD * width
        assert (f.lobe_points - 1) % (b * b) == 0
    assert lobe_block_for(gw.Flood(lobe_sharpness=float("inf")), 0.05) == 4
    assert lobe_block_for(gw.Flood(lobe_points=1), 0.05) == 4
    assert lobe_block_for(gw.Flood(lobe_points=37, lobe_block=3), 0.0029) == 3  # 36 side points over 3 x 3
    assert lobe_block_for(gw.Flood(lobe_points=37, lobe_block=3), 0.006) == 2  # 3 x 3 too wide; 36 over 2 x 2
    assert lobe_block_for(f, 0.0) == 4  # no footprint known (degenerate): as configured


@pytest.mark.parametrize("has_ground", [True, False])
@pytest.mark.parametrize("far_field", [None, "scene", "infinite"])
def test_far_field_default_is_resolved_at_prepare_and_a_given_value_is_honoured(has_ground, far_field):
    """None (the default): the scene's box where the scene has ground, the horizon where it has
    none (a head on a wall); "scene" and "infinite" given explicitly are kept on either scene
    (an explicit "scene" on a groundless scene was overridden to the horizon: review L4)."""
    from geoweather.geometry.planes import Plane
    from geoweather.weather.flood import stages

    cfg = gw.Flood(level_m=0.2, far_field=far_field)
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.2)
    bounds = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 1.0]])
    surface = stages.water_surface(cfg, plane, stages.wave_field(cfg, plane, seed=0), bounds, has_ground=has_ground)
    bounded = far_field == "scene" or (far_field is None and has_ground)
    assert (surface.extent is not None) == bounded
    if bounded:  # the box seen on the plane: water inside it, none past it
        assert surface.is_wet(np.array([[0.0, 0.0, 0.2], [5.0, 0.0, 0.2]], np.float32)).tolist() == [True, False]
    else:
        assert surface.is_wet(np.array([[50.0, 0.0, 0.2]], np.float32))[0]
