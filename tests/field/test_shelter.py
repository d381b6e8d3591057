"""The roof evidence (`field.shelter`): density the training sightlines reached and did not see past.

Hand-made density grids (cells of 5 cm over a 2 x 2 x 1 m box) seen by hand-placed cameras,
through the public path (`build_evidence`, `fall_transmittance`); the compiled kernels against
their numpy definitions.
"""
from __future__ import annotations

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.field._reference import fall_tau_reference, sightlines_reference
from geoweather.field.shelter import ShelterConfig, box_span, build_evidence, cell_normals, fall_transmittance, grid_span

VOX = 0.05
LO = np.array([-1.0, -1.0, 0.0])
SHAPE = (40, 40, 20)
UP = np.array([0.0, 0.0, 1.0])


def _centres():
    ax = [LO[a] + (np.arange(SHAPE[a]) + 0.5) * VOX for a in range(3)]
    return np.meshgrid(*ax, indexing="ij")


def _ground(sigma_ground=400.0):
    x, y, z = _centres()
    return np.where(z < 0.1, sigma_ground, 0.0).astype(np.float32)


def _ring(n=8, radius=2.5, height=2.0, target=(0.0, 0.0, 0.3), size=(128, 96), fov=40.0):
    cams = [Camera.look_at((radius * np.cos(a), radius * np.sin(a), height), target, width=size[0], height=size[1], fov_y_deg=fov)
            for a in np.linspace(0, 2 * np.pi, n, endpoint=False)]
    cams.append(Camera.look_at((0.0, 0.0, 3.0), target, width=size[0], height=size[1], fov_y_deg=fov, up=(0.0, 1.0, 0.0)))
    return cams


def _up_T(grid, xy, z0, *, start=0.0, t_min=0.0):
    p = np.array([[x, y, z0] for x, y in xy], np.float64)
    return fall_transmittance(grid, LO, VOX, p, np.broadcast_to(UP, p.shape), start=start, t_min=t_min)


def _cell(x, y, z):
    return tuple(int(np.floor((c - LO[a]) / VOX)) for a, c in enumerate((x, y, z)))


def test_an_opaque_slab_seen_by_cameras_over_a_ground_shelters_it():
    """A slab 40 cm over the ground, seen from above and around: its skin is reached and not seen
    past, its core (no sightline reaches it) is hidden behind that skin only: both count; the
    ground under it falls blocked through the roof density, the open ground beside it open."""
    x, y, z = _centres()
    sig = _ground()
    slab = (np.abs(x) < 0.3) & (np.abs(y) < 0.3) & (z >= 0.5) & (z < 0.6)
    sig[slab] = 400.0
    ev = build_evidence(sig, LO, VOX, _ring(), past=0.1)
    roof = ev.roof()
    assert roof[_cell(0.0, 0.0, 0.575)] == sig[_cell(0.0, 0.0, 0.575)]  # the slab's top skin
    core = _cell(0.0, 0.0, 0.525)
    assert ev.reached[core] == 0 and not ev.skin_mask()[core] and ev.roof_mask()[core]  # enclosed
    T = _up_T(roof, [(0.0, 0.0), (0.1, -0.1), (0.7, 0.7), (-0.8, 0.2)], 0.1, start=0.1)
    assert T[0] < 1e-6 and T[1] < 1e-6
    assert T[2] == 1.0 and T[3] == 1.0
    s = ev.stats
    assert s["dense_roof"] > 0 and s["cameras"] == 9  # the ground and the slab: skin, the rest enclosed
    assert s["dense_roof"] + s["dense_unreached"] + s["dense_seen_past"] == s["dense_cells"]
    assert 0 < s["dense_enclosed"] < s["dense_roof"]
    assert s["dense_unreached"] == 0  # the stop cell read at its step's midpoint (01c3258): 748 left unreached before (final read X1)


def test_a_soft_roof_every_camera_stops_in_shelters():
    """A 20 cm slab of optical depth 1 straight through (T 0.37: the field blocks the flake):
    every sightline stops inside it, so its skin alone holds about ln 2 along them and a fall ray
    through the skin keeps T 0.61 (review shelter-1); its core, hidden behind that skin only,
    counts (`enclosed`), and the ground under it is sheltered as the field itself says."""
    x, y, z = _centres()
    sig = _ground()
    slab = (np.abs(x) < 0.5) & (np.abs(y) < 0.5) & (z >= 0.5) & (z < 0.7)
    sig[slab] = 1.0 / 0.2
    ev = build_evidence(sig, LO, VOX, _ring(), past=0.1)
    xy = [(0.0, 0.0), (0.2, 0.1)]
    assert (_up_T(sig, xy, 0.1, start=0.1) < 0.5).all()
    assert (_up_T(ev.roof(enclosed=False), xy, 0.1, start=0.1) > 0.5).all()  # the skin alone lets it through
    assert (_up_T(ev.roof(), xy, 0.1, start=0.1) < 0.5).all()


def test_a_thin_haze_sheet_every_camera_sees_past_does_not_shelter():
    """A 5 cm sheet of optical depth 0.2 straight through, 50 cm over the whole ground: every
    sightline keeps T >= 0.5 through it and 10 cm on (at most 0.2 / cos 60 deg = 0.4 along the
    ring's rays), so none of it is a roof, and a fall ray from the ground keeps T = 1 where the
    field itself takes it to e^-0.2."""
    x, y, z = _centres()
    sig = _ground()
    sheet = (z >= 0.5) & (z < 0.55)
    sig[sheet] = 0.2 / VOX
    ev = build_evidence(sig, LO, VOX, _ring(), past=0.1)
    assert (ev.reached[sheet] > 0).mean() > 0.5
    assert not ev.roof_mask()[sheet].any()
    xy = [(0.0, 0.0), (0.4, -0.3)]
    np.testing.assert_allclose(_up_T(sig, xy, 0.1, start=0.1), np.exp(-0.2), rtol=1e-6)
    np.testing.assert_array_equal(_up_T(ev.roof(), xy, 0.1, start=0.1), 1.0)


def test_haze_near_a_surface_is_its_skin_and_farther_off_is_seen_past():
    """A light haze (T 0.9 down to the ground) seen from above: its cells within `past` (10 cm) of
    the ground are skin (no sightline keeps T >= 1/2 10 cm beyond them), those 20 cm up are seen
    past (each sightline still has T >= 1/2 10 cm under them); with past 0 the near ones are seen
    past too."""
    x, y, z = _centres()
    sig = _ground()
    sig[(z >= 0.1) & (z < 0.8)] = 0.15
    top = [Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), width=60, height=60, fov_y_deg=20, up=(0.0, 1.0, 0.0))]
    ev = build_evidence(sig, LO, VOX, top, past=0.1)
    near, far = _cell(0.0, 0.0, 0.125), _cell(0.0, 0.0, 0.325)
    assert ev.reached[near] and ev.reached[far]
    assert ev.skin_mask()[near] and not ev.skin_mask()[far]
    assert not build_evidence(sig, LO, VOX, top, past=0.0).skin_mask()[near]


def test_density_no_camera_reaches_does_not_shelter():
    """A blob that would stop the flakes (as the field is) under a haze curtain: the camera above
    stops in the curtain, which a camera from the side sees past (not skin), and no camera reaches
    the blob: it is hidden behind unattested density only, so neither counts and the ground under
    them falls open; the field as it is blocks it. A blob outside every camera's view counts no
    more."""
    x, y, z = _centres()
    sig = _ground()
    curtain = (np.abs(x) < 0.5) & (np.abs(y) < 0.05) & (z >= 0.6) & (z < 0.8)
    blob = (np.abs(x) < 0.1) & (np.abs(y) < 0.05) & (z >= 0.3) & (z < 0.4)
    away = (x > 0.7) & (y > 0.7) & (z >= 0.3) & (z < 0.4)
    sig[curtain] = 5.0
    sig[blob] = 30.0
    sig[away] = 30.0
    cams = [Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.5), width=64, height=16, fov_y_deg=4, up=(0.0, 1.0, 0.0)),
            Camera.look_at((0.0, -2.0, 0.7), (0.0, 0.0, 0.7), width=64, height=16, fov_y_deg=5)]
    ev = build_evidence(sig, LO, VOX, cams, past=0.1, config=ShelterConfig(rays_per_cell=3.0))
    assert (ev.reached[blob] == 0).all() and (ev.hidden_unattested[blob] > 0).all()
    assert not ev.roof_mask()[blob].any() and not ev.roof_mask()[away].any()
    # the side camera crosses the curtain's face (its passes count) above its lowest row, whose
    # blurred normal is the underside's: skimmed along it, not seen past (`cross_cos`)
    assert (ev.seen_past[curtain & (np.abs(x) < 0.2) & (z >= 0.65)] > 0).all()
    assert _up_T(sig, [(0.0, 0.0)], 0.1)[0] < 0.05  # the field as it is: e^-4
    assert _up_T(ev.roof(), [(0.0, 0.0)], 0.1, start=0.05)[0] >= 0.5
    every = build_evidence(sig, LO, VOX, cams, past=0.1, config=ShelterConfig(rays_per_cell=3.0, cross_cos=0.0))
    assert (every.seen_past[curtain & (np.abs(x) < 0.2)] > 0).all()
    assert _up_T(every.roof(), [(0.0, 0.0)], 0.1, start=0.05)[0] == 1.0


@pytest.mark.xfail(strict=True, reason="final read B1 of session 17: in a one-cell-thick sheet the gradient across it "
                   "is zero by symmetry, so the cell's normal lies in the sheet's plane, face-on passes count as "
                   "edge-on (`cross_cos`) and haze every camera sees through becomes roof (0.08 of the sheet, "
                   "0.22-0.26 with 10 % noise); structure-tensor normals clear it but break the skimmed-roof case")
def test_a_thin_haze_sheet_every_camera_sees_through_face_on_is_no_roof():
    x, y, z = _centres()
    sig = _ground()
    sheet = (np.abs(z - 0.525) < 0.5 * VOX) & (np.abs(x) < 0.3) & (np.abs(y) < 0.3)
    sig[sheet] = 0.4 / VOX
    ev = build_evidence(sig, LO, VOX, _ring(n=12, radius=2.5, height=2.0), past=0.1,
                        config=ShelterConfig(rays_per_cell=2.0, cross_cos=0.7))
    assert (ev.reached[sheet] > 0).mean() > 0.9  # the cameras do reach it
    assert not ev.roof_mask()[sheet].any()


def test_rays_parallel_to_the_grids_planes():
    """Rays with direction components exactly 0, on and between cell faces: the slab test keeps
    them inside between a pair of planes or misses, the kernels agree with their definitions and
    with the optical depth by hand."""
    sig = _ground()
    o = np.array([[0.0, 0.0, 0.9], [0.05, 0.35, 0.9], [-1.0, 0.0, 0.05], [1.5, 0.0, 0.05], [0.0, 1.2, 0.5]])
    d = np.array([[0, 0, -1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
    tn, tf = box_span(LO, LO + np.array(SHAPE) * VOX, o, d)
    np.testing.assert_allclose(tn[:3], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(tf[:3], [0.9, 0.9, 2.0])
    assert tf[3] <= tn[3] and tf[4] <= tn[4]  # outside between no pair of planes: misses
    T = fall_transmittance(sig, LO, VOX, o, d, start=0.0)
    np.testing.assert_allclose(T, [np.exp(-40.0), np.exp(-40.0), np.exp(-800.0), 1.0, 1.0], rtol=1e-9)
    np.testing.assert_allclose(T, np.exp(-fall_tau_reference(sig, LO, VOX, o, d, tn, tf, 0.5 * VOX)), rtol=1e-12)
    down = [Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), width=9, height=9, fov_y_deg=1e-3, up=(0.0, 1.0, 0.0))]
    ev = build_evidence(sig, LO, VOX, down, past=0.1)
    top = _cell(0.0, 0.0, 0.075)
    assert ev.reached[top] == 1 and ev.seen_past[top] == 0 and ev.reached[_cell(0.0, 0.0, 0.025)] == 0


def test_a_camera_inside_the_box_reaches_from_where_it_stands():
    """A camera inside the box: its sightlines start at it (nothing behind it is reached), and
    the kernel's counts are the reference's."""
    sig = _ground()
    cam = Camera.look_at((0.0, 0.0, 0.6), (0.5, 0.0, 0.0), width=24, height=18, fov_y_deg=40)
    ev = build_evidence(sig, LO, VOX, [cam], past=0.1)
    ref = build_evidence(sig, LO, VOX, [cam], past=0.1, reference=True)
    np.testing.assert_array_equal(ev.reached, ref.reached)
    np.testing.assert_array_equal(ev.seen_past, ref.seen_past)
    x, y, z = _centres()
    assert ev.reached[_cell(0.0, 0.0, 0.6)] == 1
    assert (ev.reached[x < -0.2] == 0).all()  # behind the camera
    assert ev.roof_mask()[_cell(0.5, 0.0, 0.075)]


def test_an_empty_field_has_no_roof():
    """Zero density: every sightline leaves the box with T = 1, every cell it crossed is seen
    past, nothing is a roof, every fall ray is open."""
    sig = np.zeros(SHAPE, np.float32)
    ev = build_evidence(sig, LO, VOX, _ring(), past=0.1)
    assert ev.stats["cells_reached"] > 0 and ev.stats["dense_cells"] == 0
    assert not ev.roof_mask().any()
    np.testing.assert_array_equal(ev.reached > 0, ev.seen_past > 0)
    np.testing.assert_array_equal(_up_T(ev.roof(), [(0.0, 0.0), (0.5, 0.5)], 0.0), 1.0)


def test_a_huge_density_stops_at_its_skin_without_nan():
    """A ground of float32's largest density (and an infinite one): sightlines stop at its first
    cell (reached, not seen past: a skin one cell deep, the inside enclosed), no NaN anywhere; a fall ray from inside it
    is blocked, one from above open."""
    for big in (np.finfo(np.float32).max, np.inf):
        sig = _ground(big)
        ev = build_evidence(sig, LO, VOX, _ring(), past=0.1)
        assert ev.skin_mask()[_cell(0.0, 0.0, 0.075)] and not ev.skin_mask()[_cell(0.0, 0.0, 0.025)]
        assert ev.roof_mask()[_cell(0.0, 0.0, 0.025)]  # the ground's inside, behind its skin only
        T = _up_T(ev.roof(), [(0.0, 0.0), (0.3, 0.2)], 0.02)
        assert np.isfinite(T).all() and (T == 0.0).all()
        np.testing.assert_array_equal(_up_T(ev.roof(), [(0.0, 0.0)], 0.2), 1.0)


def test_kernels_agree_with_their_numpy_definitions_on_a_random_field():
    """A random field (sparse, heavy-tailed densities) seen by the ring: the compiled sightlines
    give exactly the reference's counts; the compiled fall march its optical depth."""
    rng = np.random.default_rng(3)
    sig = (rng.random(SHAPE) ** 12 * 200).astype(np.float32)
    cams = _ring(n=5, size=(30, 24))
    for cc in (0.0, 0.7):  # every pass, and only the passes that cross a cell's surface
        a = build_evidence(sig, LO, VOX, cams, past=0.12, config=ShelterConfig(rays_per_cell=2.0, cross_cos=cc))
        b = build_evidence(sig, LO, VOX, cams, past=0.12, config=ShelterConfig(rays_per_cell=2.0, cross_cos=cc), reference=True)
        np.testing.assert_array_equal(a.reached, b.reached)
        np.testing.assert_array_equal(a.seen_past, b.seen_past)
        np.testing.assert_array_equal(a.hidden_attested, b.hidden_attested)
        np.testing.assert_array_equal(a.hidden_unattested, b.hidden_unattested)
        assert 0 < a.roof_mask().sum() < (sig > 0).sum()
        if cc == 0.0:
            every = a.seen_past
    assert (a.seen_past <= every).all() and (a.seen_past < every).any()  # grazing passes dropped, none added
    o = rng.uniform(LO, LO + np.array(SHAPE) * VOX, (300, 3))
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tn, tf = grid_span(LO, VOX, SHAPE, o, d, near=0.03)
    np.testing.assert_allclose(fall_transmittance(sig, LO, VOX, o, d, start=0.03),
                               np.exp(-fall_tau_reference(sig, LO, VOX, o, d, tn, tf, 0.5 * VOX)), rtol=1e-9, atol=1e-300)
    r, p, st = sightlines_reference(sig, LO, VOX, o, d, tn, tf, 0.5 * VOX, np.log(2.0), 0.1)
    assert (p <= r).all() and np.isinf(st).any() and np.isfinite(st).any()


def test_the_share_of_cameras_that_see_past_decides_a_roof():
    """`share`: a cell reached by 4 cameras of which 1 sees past is a roof at share 0.25, not at 0."""
    sig = _ground()
    ev = build_evidence(sig, LO, VOX, _ring(n=3), past=0.1)
    ev.reached[0, 0, 0], ev.seen_past[0, 0, 0] = 4, 1
    assert not ev.roof_mask(0.0)[0, 0, 0] and ev.roof_mask(0.25)[0, 0, 0] and not ev.roof_mask(0.2)[0, 0, 0]


def test_bad_evidence_settings_are_one_line_errors():
    with pytest.raises(ConfigError, match="evidence cells"):
        ShelterConfig(cells=1)
    with pytest.raises(ConfigError, match="evidence cells"):
        ShelterConfig(cells=128.5)
    with pytest.raises(ConfigError, match="evidence reach_t"):
        ShelterConfig(reach_t=1.5)
    with pytest.raises(ConfigError, match="evidence reach_t: must be above 0"):
        ShelterConfig(reach_t=0.0)  # no sightline would stop: an empty roof, silently (final read X7)
    with pytest.raises(ConfigError, match="evidence share"):
        ShelterConfig(share=-0.1)
    with pytest.raises(ConfigError, match="evidence rays_per_cell"):
        ShelterConfig(rays_per_cell=0.0)
    with pytest.raises(ConfigError, match="evidence cross_cos"):
        ShelterConfig(cross_cos=1.5)
    with pytest.raises(ConfigError, match="evidence normal_blur"):
        ShelterConfig(normal_blur=-1.0)
    with pytest.raises(ConfigError, match="evidence past"):
        build_evidence(np.zeros(SHAPE, np.float32), LO, VOX, [], past=-1.0)


def test_a_soft_grounds_own_skin_does_not_roof_its_fall_ray():
    """A trained field's ground is soft: its density ramps up over a few cells, so the cells its
    cameras cross before T falls to 1/2 lie above the surface (the mesh sits at T = 1/2), are
    reached and not seen past: skin. A fall ray from the surface through them is blocked at start
    0 and open from two cells up, where nothing else is above."""
    x, y, z = _centres()
    sig = np.where(z < 0.1, 400.0, np.where(z < 0.2, 800.0 * (0.2 - z), 0.0)).astype(np.float32)
    ev = build_evidence(sig, LO, VOX, _ring(), past=0.1)
    zs = 0.2 - np.sqrt(np.log(2.0) / 400.0)  # where a vertical sightline's T falls to 1/2 (tau = 400 (0.2 - z)^2)
    xy = [(0.0, 0.0), (0.35, -0.2)]
    assert (_up_T(ev.roof(), xy, zs, start=0.0) < 0.5).all()
    np.testing.assert_array_equal(_up_T(ev.roof(), xy, zs, start=2 * VOX) >= 0.5, True)


def test_a_soft_roof_sheet_skimmed_by_low_cameras_still_shelters():
    """A 10 cm roof sheet of optical depth 1 straight through (T 0.37: the field blocks the flake)
    0.6 m square, 40 cm over the ground, seen from above and by a ring of low cameras 40 cm over
    it: their shallow sightlines meet its cells edge-on and see 10 cm past some of them. Counted
    as seen past (cross_cos 0, session 16's rule: box_under_roof's leak), 0.31 of the ground
    under it falls open; counted only where a sightline crosses the cell's surface (|d . n| >=
    0.7, the default: an edge-on sightline reaches a cell but does not see past it), none does."""
    x, y, z = _centres()
    sig = _ground()
    sheet = (np.abs(x) < 0.3) & (np.abs(y) < 0.3) & (z >= 0.5) & (z < 0.6)
    sig[sheet] = 10.0
    cams = _ring(n=12, radius=2.5, height=0.9, target=(0.0, 0.0, 0.5)) + _ring(n=8, radius=2.5, height=2.0)
    xs = np.linspace(-0.275, 0.275, 12)
    xy = [(a, b) for a in xs for b in xs]
    assert (_up_T(sig, xy, 0.1, start=0.1) < 0.5).all()
    every = build_evidence(sig, LO, VOX, cams, past=0.1, config=ShelterConfig(cross_cos=0.0))
    assert (_up_T(every.roof(), xy, 0.1, start=0.1) >= 0.5).mean() > 0.25  # the leak
    ev = build_evidence(sig, LO, VOX, cams, past=0.1)
    assert ev.config.cross_cos == 0.7
    assert (_up_T(ev.roof(), xy, 0.1, start=0.1) < 0.5).all()
    np.testing.assert_array_equal(_up_T(ev.roof(), [(0.7, 0.7), (-0.8, 0.2)], 0.1, start=0.1), 1.0)  # open ground stays open


def test_cell_normals_of_a_slab_face_it_and_are_zero_in_empty_space():
    """The normals `cross_cos` reads: across a slab's top face, along the vertical; far from any
    density (no gradient), zero vectors, where every pass counts."""
    x, y, z = _centres()
    sig = np.where(z < 0.3, 100.0, 0.0).astype(np.float32)
    n = cell_normals(sig, 1.0, VOX)
    top = _cell(0.0, 0.0, 0.325)
    np.testing.assert_allclose(np.abs(n[:, top[0], top[1], top[2]]), [0.0, 0.0, 1.0], atol=1e-5)
    far = _cell(0.0, 0.0, 0.925)
    np.testing.assert_array_equal(n[:, far[0], far[1], far[2]], 0.0)
    assert not cell_normals(np.zeros(SHAPE, np.float32), 1.0, VOX).any()


def test_a_saturated_cell_does_not_zero_the_other_cells_normals():
    """A bake that saturated one cell (float32's largest, as `bake_density` maps +inf) or holds
    one of 1e9: every other surface keeps its normal (review shelter-4: normalising by the
    largest density zeroed them all, which silently turned `cross_cos` off)."""
    x, y, z = _centres()
    sig = np.where(z < 0.3, 100.0, 0.0).astype(np.float32)
    ref = cell_normals(sig, 1.0, VOX)
    top = _cell(0.0, 0.0, 0.325)
    for hot in (np.finfo(np.float32).max, 1e9, np.inf):
        s2 = sig.copy()
        s2[_cell(0.8, 0.8, 0.9)] = hot
        n = cell_normals(s2, 1.0, VOX)
        assert np.isfinite(n).all()
        np.testing.assert_allclose(n[:, top[0], top[1], top[2]], ref[:, top[0], top[1], top[2]], atol=1e-6)
        assert (np.abs(n).sum(0) > 0).sum() >= (np.abs(ref).sum(0) > 0).sum()
