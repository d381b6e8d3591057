"""Ground-plane fitting against scenes whose ground is known."""
import numpy as np
import pytest

import data_gen
from data_gen import MeshBuilder
from geoweather.config import ConfigError
from geoweather.conventions import LABELS
from geoweather.geometry.planes import (Plane, fit_ground_plane, fit_plane_lstsq, fit_plane_ransac, ground_faces,
                                       ransac_plane_model, sample_faces)


@pytest.fixture(scope="module")
def street():
    return data_gen.build_street(data_gen.StreetSpec(seed=0, detail=0.5))


def test_street_ground_is_the_road_at_z0_with_normal_up(street):
    fit = fit_ground_plane(street.vertices, street.faces, street.face_labels, seed=0)
    assert fit.method == "labels"
    assert fit.plane.angle_to([0, 0, 1]) < 0.01  # degrees
    assert abs(fit.plane.offset) < 2e-3  # metres: z = 0
    assert fit.plane.normal[2] > 0
    assert fit.inlier_fraction > 0.7  # road + flat terrain; sidewalks (0.15 m), plaza, dip are out


def test_unlabelled_scene_falls_back_to_the_lowest_dominant_horizontal_plane(street):
    labels = np.full(len(street.faces), LABELS["building"], np.uint8)
    fit = fit_ground_plane(street.vertices, street.faces, labels, seed=0)
    assert fit.method == "lowest_horizontal"
    assert fit.plane.angle_to([0, 0, 1]) < 0.01
    assert abs(fit.plane.offset) < 2e-3


def test_fit_is_deterministic_in_the_seed(street):
    a = fit_ground_plane(street.vertices, street.faces, street.face_labels, seed=7)
    b = fit_ground_plane(street.vertices, street.faces, street.face_labels, seed=7)
    np.testing.assert_array_equal(a.plane.normal, b.plane.normal)
    assert a.plane.offset == b.plane.offset


def _noisy_ground(n=20000, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-20, 20, (n, 2)), rng.normal(0, 0.02, n)]  # 2 cm of noise: a fused mesh's ground


def test_fit_ground_plane_of_a_noisy_ground_is_the_same_every_call():
    # Open3D's segment_plane drew from its unseeded global generator: every call (and every
    # process) another plane, 0.004-0.008 deg and 0.6-0.9 mm apart on these points.
    p = _noisy_ground()
    a, fa = fit_plane_ransac(p, rng=np.random.default_rng(3))
    b, fb = fit_plane_ransac(p, rng=np.random.default_rng(3))
    assert np.array_equal(a.normal, b.normal) and a.offset == b.offset and fa == fb
    c, _ = fit_plane_ransac(p)
    d, _ = fit_plane_ransac(p)
    assert np.array_equal(c.normal, d.normal) and c.offset == d.offset
    assert a.angle_to([0, 0, 1]) < 0.05 and abs(a.offset) < 2e-3


def test_fit_ground_plane_of_a_noisy_ground_is_the_same_in_another_process():
    import subprocess
    import sys
    code = ("import numpy as np; from geoweather.geometry.planes import fit_plane_ransac; "
            "rng = np.random.default_rng(0); n = 20000; "
            "p = np.c_[rng.uniform(-20, 20, (n, 2)), rng.normal(0, 0.02, n)]; "
            "a, _ = fit_plane_ransac(p, rng=np.random.default_rng(5)); print(*a.normal.tolist(), a.offset)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    a, _ = fit_plane_ransac(_noisy_ground(), rng=np.random.default_rng(5))
    assert [float(x) for x in out] == [*a.normal.tolist(), a.offset]


def test_street_ground_plane_does_not_depend_on_the_ransac_draw(street):
    # The street's ground (road, flat terrain, a dip) is not exactly planar: two least-squares
    # passes from different RANSAC candidates ended 3e-8 rad apart; refitting to the inliers'
    # fixed point ends on one plane (the behaviour pins' plane, which Open3D's candidate reached).
    idx, _ = ground_faces(street.vertices, street.faces, street.face_labels, (0, 0, 1))
    p = sample_faces(street.vertices, street.faces[idx], 20000, np.random.default_rng(0))
    fits = [fit_plane_ransac(p, rng=np.random.default_rng(s))[0] for s in range(12)]  # 2 passes: 3 planes
    for f in fits[1:]:
        assert np.array_equal(f.normal, fits[0].normal) and f.offset == fits[0].offset


def test_ransac_of_collinear_points_is_a_clear_error():
    line = np.c_[np.linspace(0, 1, 50), np.zeros(50), np.zeros(50)]
    with pytest.raises(ValueError, match="span no plane"):
        ransac_plane_model(line, np.random.default_rng(0))
    with pytest.raises(ValueError, match="N >= 3"):
        ransac_plane_model(np.zeros((2, 3)), np.random.default_rng(0))


def test_ransac_picks_the_plane_with_most_inliers_of_two():
    rng = np.random.default_rng(1)
    low = np.c_[rng.uniform(-5, 5, (3000, 2)), np.zeros(3000)]
    high = np.c_[rng.uniform(-5, 5, (1000, 2)), np.full(1000, 0.15)]  # a sidewalk above the road
    plane = ransac_plane_model(np.concatenate([high, low]), rng, distance_m=0.03)
    assert plane.angle_to([0, 0, 1]) < 1e-6 and abs(plane.offset) < 1e-9


def test_ransac_on_a_tilted_plane_with_clutter_matches_least_squares_on_its_true_points():
    rng = np.random.default_rng(0)
    n = Plane(np.array([0.05, -0.1, 1.0]), 2.0)
    e1, e2 = n.frame()
    uv = rng.uniform(-20, 20, (4000, 2))
    on = n.origin + uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(0, 0.003, (4000, 1)) * n.normal
    clutter = rng.uniform(-20, 20, (1500, 3)) + [0, 0, 5]
    fit, frac = fit_plane_ransac(np.concatenate([on, clutter]), up=(0, 0, 1))
    ref = fit_plane_lstsq(on)
    assert fit.angle_to(ref.normal) < 0.02
    assert fit.offset == pytest.approx(ref.offset, abs=2e-3)
    assert fit.angle_to(n.normal) < 0.05
    assert frac == pytest.approx(4000 / 5500, abs=0.02)


def test_lowest_horizontal_ignores_a_small_pit_and_the_roofs():
    b = MeshBuilder()
    b.add_quad((-10, -10, 0), (20, 0, 0), (0, 20, 0), "building", (0.5, 0.5, 0.5), nu=4, nv=4)
    b.add_quad((2, 2, -2), (0.5, 0, 0), (0, 0.5, 0), "building", (0.5, 0.5, 0.5))  # a small pit floor
    b.add_box((-8, -8, 0), (-2, -2, 6), "building", (0.5, 0.5, 0.5))  # a roof at 6 m
    m = b.build()
    idx, method = ground_faces(m.vertices, m.faces, m.face_labels, (0, 0, 1))
    assert method == "lowest_horizontal"
    fit = fit_ground_plane(m.vertices, m.faces, m.face_labels)
    assert abs(fit.plane.offset) < 1e-6 and fit.plane.angle_to([0, 0, 1]) < 1e-4


def test_area_sampling_is_uniform_by_area():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 3, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])  # areas 0.5 and 4.5
    p = sample_faces(v, f, 20000, np.random.default_rng(0))
    assert np.mean(p[:, 0] >= 10) == pytest.approx(0.9, abs=0.01)


@pytest.mark.parametrize("mesh", [data_gen.empty(), None], ids=["empty_scene", "only_walls"])
def test_scene_with_no_ground_is_a_one_line_config_error(mesh):
    if mesh is None:  # a lone vertical wall labelled building
        b = MeshBuilder()
        b.add_quad((0, 0, 0), (5, 0, 0), (0, 0, 3), "building", (0.5, 0.5, 0.5))
        mesh = b.build()
    with pytest.raises(ConfigError) as e:
        fit_ground_plane(mesh.vertices, mesh.faces, mesh.face_labels, where="flood.ground_plane")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("flood.ground_plane:") and "no ground" in msg


def test_plane_with_zero_normal_is_rejected():
    with pytest.raises(ValueError):
        Plane(np.zeros(3), 1.0)


def test_flat_area_spread_over_many_bands_takes_the_band_with_the_most():
    # twelve horizontal tiles 1 m apart in height (a scene in large units, or terraces), the one
    # at 5 m a little wider: no 0.5 m band holds 10 % of the flat area (the widest 9.8 %), so the
    # fallback takes the band that holds the most (it raised IndexError)
    b = MeshBuilder()
    for k in range(12):
        side = 1.1 if k == 5 else 1.0
        b.add_quad((3.0 * k, 0, float(k)), (side, 0, 0), (0, side, 0), "building", (0.5, 0.5, 0.5))
    m = b.build()
    idx, method = ground_faces(m.vertices, m.faces, m.face_labels, (0, 0, 1))
    assert method == "lowest_horizontal"
    heights = m.vertices[m.faces[idx]][..., 2]
    assert 5.0 in heights and np.all(np.abs(heights - 5.0) <= 1.0 + 1e-9)
