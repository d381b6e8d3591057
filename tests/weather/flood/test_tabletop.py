"""The default flood on a table top (`scene_frame.support_kind`): water on the table, at a share
of what stands on it, level in the world and ending at the table's edge, not out in the air."""
import numpy as np
import pytest
import trimesh

import geoweather as gw
from geoweather.geometry.planes import Plane
from geoweather.geometry.scene_frame import Estimate, SceneFrame
from geoweather.scene.appearance import MeshAppearance
from geoweather.scene.scene import Scene
from geoweather.weather.flood import stages

OBJECT_TOP_M = 0.24


def yaw(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def tabletop_scene(ground_method: str = "tabletop", tilt_deg: float = 0.0, yaw_deg: float = 0.0,
                   round_table: bool = False) -> Scene:
    """A 0.6 x 0.5 table top at z = 0 (its faces tilted by tilt_deg about x: a noisy reconstruction;
    turned by yaw_deg about z; or a round one of radius 0.3), a 0.2 x 0.12 x 0.24 box on it, and a
    band of a room's walls below it, in the scene frame."""
    t = np.radians(tilt_deg)
    if round_table:
        table = trimesh.creation.cylinder(radius=0.3, height=0.02, sections=64)
        table.apply_translation([0, 0, -0.01])
    else:
        table = trimesh.Trimesh([[-0.3, -0.25, 0], [0.3, -0.25, 0], [0.3, 0.25, 0], [-0.3, 0.25, 0]], [[0, 1, 2], [0, 2, 3]])
        table = table.subdivide().subdivide().subdivide()
    rot = yaw(yaw_deg) @ np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    table.vertices = np.asarray(table.vertices) @ rot.T
    box = trimesh.creation.box(extents=(0.2, 0.12, OBJECT_TOP_M))
    box.apply_translation([0, 0, OBJECT_TOP_M / 2])
    wall = trimesh.Trimesh([[-0.8, 0.8, -0.75], [0.8, 0.8, -0.75], [0.8, 0.8, -0.45], [-0.8, 0.8, -0.45]], [[0, 1, 2], [0, 2, 3]])
    m = trimesh.util.concatenate([table, box, wall])
    f = np.asarray(m.faces, np.int64)
    frame = SceneFrame(ground=Estimate(ground_method, 1.0), scale_est=Estimate("tabletop_distance", 0.3))
    return Scene("table", np.asarray(m.vertices, np.float32), f, np.zeros(len(f), np.uint8),
                 MeshAppearance(np.full((len(f), 3), 0.5, np.float32)), frame=frame)


def test_the_default_flood_on_a_table_top_stands_on_the_table_at_a_share_of_what_stands_on_it():
    scene = tabletop_scene()
    assert scene.ground_reference == "tabletop"
    layer = gw.Flood(wave_amplitude_m=0.0).prepare(scene, [], seed=0)
    level = layer.config.level_m
    assert level == pytest.approx(stages.TABLETOP_LEVEL_SHARE * OBJECT_TOP_M, rel=1e-6)
    assert "table top" in layer.level_from and layer.describe()["level_m"] == level
    s = layer.surface
    np.testing.assert_array_equal(s.level_plane.normal, [0.0, 0.0, 1.0])  # level in the world
    assert s.level_plane.offset == pytest.approx(level)
    lo, hi = s.extent
    assert -0.33 < lo[0] < -0.27 and 0.27 < hi[0] < 0.33 and -0.28 < lo[1] < -0.22 and 0.22 < hi[1] < 0.28
    under = np.array([[0.2, 0.1, 0.5 * level], [0.5, 0.0, 0.5 * level], [0.0, 0.6, 0.5 * level]], np.float32)
    np.testing.assert_array_equal(layer.submerged(under, 0.0), [True, False, False])  # on the table, past its edges
    assert "table top" in layer.describe()["water_extent"]


@pytest.mark.parametrize("yaw_deg, round_table", [(30.0, False), (45.0, False), (0.0, True)])
def test_the_water_on_a_turned_or_round_table_stays_on_it(yaw_deg, round_table):
    """A table not lined up with the plane's frame, and a round one: the water stands where its
    surface is (under the box too), and nowhere past its edges or off its corners."""
    layer = gw.Flood(wave_amplitude_m=0.0).prepare(tabletop_scene(yaw_deg=yaw_deg, round_table=round_table), [], seed=0)
    h = 0.5 * layer.config.level_m
    if round_table:
        on = [(0.25, 0.0), (0.0, -0.25), (0.17, 0.17), (0.0, 0.0)]
        off = [(0.27, 0.27), (-0.26, 0.26), (0.36, 0.0)]
    else:
        on = [(0.26, 0.2), (-0.26, -0.2), (0.0, 0.0), (0.2, -0.1)]
        off = [(0.36, 0.0), (0.0, 0.31), (0.33, 0.28), (-0.35, -0.3)]
    pts = np.array([[*(yaw(yaw_deg) @ [x, y, 0])[:2], h] for x, y in on + off], np.float32)
    np.testing.assert_array_equal(layer.submerged(pts, 0.0), [True] * len(on) + [False] * len(off))


def test_a_tilted_reconstructed_table_top_still_gets_level_water():
    """The table's faces 4 deg off (a reconstruction's noise): the water is level in the world all
    the same (a RANSAC fit of those faces would have tilted it, the bible's "tilted quad")."""
    layer = gw.Flood(wave_amplitude_m=0.0).prepare(tabletop_scene(tilt_deg=4.0), [], seed=0)
    np.testing.assert_array_equal(layer.surface.level_plane.normal, [0.0, 0.0, 1.0])


def test_a_given_level_and_far_field_are_honoured_on_a_table_top():
    scene = tabletop_scene()
    layer = gw.Flood(level_m=0.01, far_field="scene").prepare(scene, [], seed=0)
    assert layer.config.level_m == 0.01 and layer.level_from == "given"
    assert "box" in layer.describe()["water_extent"]


def test_a_floor_keeps_the_default_level_and_the_box():
    layer = gw.Flood().prepare(tabletop_scene("support_plane"), [], seed=0)
    assert (layer.config.level_m, layer.level_from) == (stages.DEFAULT_LEVEL_M, "default")
    assert "box" in layer.describe()["water_extent"]


def test_a_table_top_with_no_faces_on_it_takes_the_default_level_from_the_scene_size():
    """A tabletop frame whose mesh has no up-facing face on z = 0 (a coarse fused mesh, a table the
    box left out): a finite level from the scene's own size, not a crash."""
    box = trimesh.creation.box(extents=(0.2, 0.12, OBJECT_TOP_M))
    box.apply_translation([0, 0, 0.05 + OBJECT_TOP_M / 2])  # floating above z = 0: nothing on the table
    f = np.asarray(box.faces, np.int64)
    frame = SceneFrame(ground=Estimate("tabletop", 1.0), scale_est=Estimate("tabletop_distance", 0.3))
    scene = Scene("box", np.asarray(box.vertices, np.float32), f, np.zeros(len(f), np.uint8),
                  MeshAppearance(np.full((len(f), 3), 0.5, np.float32)), frame=frame)
    from geoweather.geometry.planes import Plane

    level, how = stages.water_level(gw.Flood(), scene, Plane(np.array([0.0, 0.0, 1.0]), 0.0), "tabletop")
    size = np.hypot(0.2, 0.12)
    assert level == pytest.approx(stages.TABLETOP_LEVEL_SHARE * 0.1 * size, rel=1e-5) and "nothing standing" in how


@pytest.mark.parametrize("wall", [False, pytest.param(True, marks=pytest.mark.xfail(strict=True, reason=(
    "review table-2, open: a wall rising through the table to the ceiling bridges what stands on it to the "
    "ceiling; the rule that fixed it (faces over a spot where surface crosses the table's level from below) "
    "marked 87 % of what stands on the bible's reconstructed cover as crossing (its fuzz) and moved the "
    "default level +56 % unargued (final read B1), so it was taken out")))], ids=["ceiling", "ceiling_and_wall"])
def test_a_ceiling_over_the_table_does_not_raise_its_level(wall):
    """What stands on a table rises from it without a gap (`stages.standing_reach`): a ceiling slab
    1.5 m above the table, over all of it (more area than the box), is separated from it by air and
    leaves the level at a share of the box's height (without the bound: 0.25 x 1.5 m). A wall from
    below the table to the ceiling through its rectangle (review table-2) should not bridge to the
    ceiling either: not met (strict xfail)."""
    scene = tabletop_scene()
    parts = [trimesh.Trimesh([[-0.4, -0.3, 1.5], [0.4, -0.3, 1.5], [0.4, 0.3, 1.5], [-0.4, 0.3, 1.5]], [[0, 2, 1], [0, 3, 2]])]
    if wall:
        parts.append(trimesh.Trimesh([[-0.4, 0.2, -0.75], [0.4, 0.2, -0.75], [0.4, 0.2, 1.5], [-0.4, 0.2, 1.5]], [[0, 1, 2], [0, 2, 3]]))
    ceiling = trimesh.util.concatenate([p.subdivide().subdivide().subdivide().subdivide().subdivide() for p in parts])
    v = np.concatenate([scene.vertices, np.asarray(ceiling.vertices, np.float32)])
    f = np.concatenate([scene.faces, np.asarray(ceiling.faces, np.int64) + len(scene.vertices)])
    roofed = Scene("table", v, f, np.zeros(len(f), np.uint8), MeshAppearance(np.full((len(f), 3), 0.5, np.float32)),
                   frame=scene.frame)
    level, how = stages.water_level(gw.Flood(), roofed, Plane(np.array([0.0, 0.0, 1.0]), 0.0), "tabletop")
    assert level == pytest.approx(stages.TABLETOP_LEVEL_SHARE * OBJECT_TOP_M, rel=1e-6) and "what stands on it" in how


def test_standing_reach_stops_at_the_first_gap():
    assert stages.standing_reach(np.array([0.0, 0.1, 0.5]), np.array([0.12, 0.2, 0.6]), 0.05) == pytest.approx(0.2)
    assert stages.standing_reach(np.array([0.3]), np.array([0.4]), 0.05) == pytest.approx(0.05)  # nothing on it
    assert stages.standing_reach(np.zeros(0), np.zeros(0), 0.05) == pytest.approx(0.05)


def test_the_table_faces_are_found_once_and_its_grid_only_where_the_water_stands_on_it(monkeypatch):
    """One flood finds the table's faces once (for its level and its water); with a far_field given
    (the water not on the table's cells) no table grid is built, and with a level given too no
    table faces are looked for."""
    calls = {"faces": 0, "grid": 0}
    faces, grid = stages.support_faces, stages.support_water

    def count_faces(*a, **k):
        calls["faces"] += 1
        return faces(*a, **k)

    def count_grid(*a, **k):
        calls["grid"] += 1
        return grid(*a, **k)

    monkeypatch.setattr(stages, "support_faces", count_faces)
    monkeypatch.setattr(stages, "support_water", count_grid)
    scene = tabletop_scene()
    layer = gw.Flood(wave_amplitude_m=0.0).prepare(scene, [], seed=0)
    assert calls == {"faces": 1, "grid": 1} and "table top" in layer.describe()["water_extent"]
    gw.Flood(wave_amplitude_m=0.0, far_field="scene").prepare(scene, [], seed=0)
    assert calls == {"faces": 2, "grid": 1}
    gw.Flood(wave_amplitude_m=0.0, far_field="scene", level_m=0.01).prepare(scene, [], seed=0)
    assert calls == {"faces": 2, "grid": 1}


def patchy_table_scene(seen_table, seen_points=None):
    """The bible's case: a reconstruction holding only a 0.1 x 0.1 patch of a 0.6 x 0.5 table (its
    textureless wood is fuzz in the mesh), a box on it, and (seen_table) the outline of the table
    its capture's own points show, in the scene frame (`SceneFrame.seen_table`)."""
    patch = trimesh.Trimesh([[0.15, 0.1, 0], [0.25, 0.1, 0], [0.25, 0.2, 0], [0.15, 0.2, 0]], [[0, 1, 2], [0, 2, 3]])
    box = trimesh.creation.box(extents=(0.2, 0.12, OBJECT_TOP_M))
    box.apply_translation([0, 0, OBJECT_TOP_M / 2])
    m = trimesh.util.concatenate([patch.subdivide().subdivide(), box])
    f = np.asarray(m.faces, np.int64)
    frame = SceneFrame(ground=Estimate("sfm_tabletop", 1.0), scale_est=Estimate("tabletop_distance", 0.3), seen_table=seen_table,
                       seen_table_points=seen_points)
    return Scene("patchy", np.asarray(m.vertices, np.float32), f, np.zeros(len(f), np.uint8),
                 MeshAppearance(np.full((len(f), 3), 0.5, np.float32)), frame=frame)


def test_water_stands_on_the_table_its_points_outline_where_the_mesh_holds_a_patch_of_it():
    """With the outline the water stands over the whole table (the patch, round the box, to its
    edges) and not past them; without it, on the patch alone; a flood given its own ground plane
    ignores the outline (it is of the frame's z = 0)."""
    outline = np.array([[-0.3, -0.25, 0], [0.3, -0.25, 0], [0.3, 0.25, 0], [-0.3, 0.25, 0]], np.float64)
    on = [(0.2, 0.15), (-0.26, -0.2), (0.26, -0.21), (-0.2, 0.2), (0.0, 0.0)]
    off = [(0.36, 0.0), (0.0, 0.31), (-0.34, -0.29)]
    h = 0.01
    pts = np.array([[x, y, h] for x, y in on + off], np.float32)
    seen = gw.Flood(level_m=0.02, wave_amplitude_m=0.0).prepare(patchy_table_scene(outline), [], seed=0)
    np.testing.assert_array_equal(seen.submerged(pts, 0.0), [True] * len(on) + [False] * len(off))
    bare = gw.Flood(level_m=0.02, wave_amplitude_m=0.0).prepare(patchy_table_scene(None), [], seed=0)
    np.testing.assert_array_equal(bare.submerged(pts, 0.0), [True] + [False] * (len(on) + len(off) - 1))
    scene = patchy_table_scene(outline)
    assert stages.seen_outline(scene, Plane(np.array([0.0, 0.0, 1.0]), 0.0)) is not None
    assert stages.seen_outline(scene, Plane(np.array([0.0, 0.0, 1.0]), 0.01)) is None


def test_the_default_level_on_an_outlined_table_is_of_what_stands_on_it_not_of_the_meshs_patch():
    """Final read A4: the mesh holds a patch of the table beside the box, not under it; the default
    level reads what stands on the table its points outline (the box, 0.24 m), not "nothing standing"
    over the patch's rectangle."""
    outline = np.array([[-0.3, -0.25, 0], [0.3, -0.25, 0], [0.3, 0.25, 0], [-0.3, 0.25, 0]], np.float64)
    seen = gw.Flood(wave_amplitude_m=0.0).prepare(patchy_table_scene(outline), [], seed=0).describe()
    assert seen["level_m"] == pytest.approx(stages.TABLETOP_LEVEL_SHARE * OBJECT_TOP_M, rel=0.02)
    assert "what stands on it" in seen["level_from"]
    bare = gw.Flood(wave_amplitude_m=0.0).prepare(patchy_table_scene(None), [], seed=0).describe()
    assert "nothing standing on it" in bare["level_from"]  # the patch alone, as before


def test_the_water_rim_on_a_turned_outline_is_its_side_not_a_staircase_of_cells():
    """The outline is tested exactly where the water is asked (review table-8): 2 mm inside a
    turned table's side (a cell is ~8 mm) the water stands, 2 mm outside it does not."""
    turn = yaw(30.0)[:2, :2]
    corners = np.array([[-0.3, -0.25], [0.3, -0.25], [0.3, 0.25], [-0.3, 0.25]]) @ turn.T
    layer = gw.Flood(level_m=0.02, wave_amplitude_m=0.0).prepare(patchy_table_scene(np.c_[corners, np.zeros(4)]), [], seed=0)
    along = np.linspace(-0.2, 0.2, 9)
    side = lambda off: np.c_[np.c_[along, np.full(9, 0.25 + off)] @ turn.T, np.full(9, 0.01)].astype(np.float32)  # noqa: E731
    assert layer.submerged(side(-0.002), 0.0).all() and not layer.submerged(side(0.002), 0.0).any()
    assert "table_outline" in layer.describe()


def l_shaped_table_points(n=320, seed=0):
    """n points spread over an L-shaped desk at z = 0 (the bible's table holds ~320 of its points):
    0.6 x 0.5 m with its 0.3 x 0.25 m corner (-x, +y) cut out; the patchy scene's mesh patch lies on
    its (+x, +y) arm, its box at the notch's inner corner."""
    rng = np.random.default_rng(seed)
    q = rng.uniform([-0.3, -0.25], [0.3, 0.25], (4 * n, 2))
    q = q[~((q[:, 0] < 0.0) & (q[:, 1] > 0.0))][:n]
    return np.c_[q, np.zeros(len(q))]


@pytest.mark.parametrize("n", [320, 2000])
def test_an_l_shaped_table_is_dry_in_its_notch_with_the_covered_outline_and_wet_on_both_arms(n):
    """Session 17's review table-10: water stood inside the convex hull of the table's points, so an
    L-shaped desk was wetted in its notch. The covered outline (table_outline="covered") leaves the
    notch dry and both arms wet, at the bible's density (320 points) and at 2000; the convex hull
    (the default) wets the notch's middle."""
    from scipy.spatial import ConvexHull

    pts = l_shaped_table_points(n)
    hull = pts[ConvexHull(pts[:, :2]).vertices]
    scene = patchy_table_scene(hull, pts)
    notch = [(-0.08, 0.1), (-0.12, 0.08), (-0.15, 0.12), (-0.22, 0.18), (-0.12, 0.2), (-0.2, 0.08)]
    arms = [(0.2, 0.15), (-0.22, -0.2), (0.2, -0.18), (0.12, 0.2), (-0.15, -0.12), (0.26, 0.0), (0.0, -0.22)]
    q = np.array([[x, y, 0.01] for x, y in notch + arms], np.float32)
    covered = gw.Flood(level_m=0.02, wave_amplitude_m=0.0, table_outline="covered").prepare(scene, [], seed=0)
    np.testing.assert_array_equal(covered.submerged(q, 0.0), [False] * len(notch) + [True] * len(arms))
    assert "covered outline" in covered.describe()["table_outline"]
    convex = gw.Flood(level_m=0.02, wave_amplitude_m=0.0).prepare(scene, [], seed=0)
    assert convex.submerged(q[:2], 0.0).all()  # the hull's side crosses the notch


def test_the_covered_outline_leaves_the_default_level_to_what_stands_inside_the_hull():
    """Session 18's final read A1: the default level read what stands inside the outline the water
    keeps to, so "covered" at a small closing radius, dropping part of the table, dropped what stands
    there (the bible 0.0171 -> 0.0035 m, this desk's box at the notch's corner 0.06 -> 0.04 m); now it
    is read inside the convex outline whatever the water's."""
    pts = l_shaped_table_points(2000)
    from scipy.spatial import ConvexHull

    scene = patchy_table_scene(pts[ConvexHull(pts[:, :2]).vertices], pts)
    levels = [gw.Flood(wave_amplitude_m=0.0, table_outline=shape, table_outline_close=close).prepare(scene, [], seed=0).config.level_m
              for shape, close in (("convex", 5.0), ("covered", 5.0), ("covered", 3.0))]
    assert levels[0] > 0.0 and levels == pytest.approx([levels[0]] * 3, rel=1e-9)


def test_the_covered_outline_knob_tends_to_the_hull_and_its_cells_converge():
    """table_outline_close is the closing disc in spacings: at 40 the outline is the points' hull
    (within 5 % of its area: the traced rim runs through the rim cells' centres); the outline's area
    on 4 cells a spacing is within 2 % of 16 cells' (the reference)."""
    from scipy.spatial import ConvexHull

    from geoweather.geometry.scene_frame import covered_outline

    xy = l_shaped_table_points(320)[:, :2]
    area = lambda p: 0.5 * abs(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))  # noqa: E731
    lo, hi = np.percentile(xy, [1, 99], axis=0)
    hull = ConvexHull(xy[((xy >= lo) & (xy <= hi)).all(1)]).volume
    assert area(covered_outline(xy, close_spacings=40.0)) == pytest.approx(hull, rel=0.05)
    fine = area(covered_outline(xy, cells_per_spacing=16))
    assert area(covered_outline(xy)) == pytest.approx(fine, rel=0.02)
    assert fine < 0.9 * hull  # the notch is out


def test_a_covered_outline_without_the_tables_points_is_a_one_line_error():
    outline = np.array([[-0.3, -0.25, 0], [0.3, -0.25, 0], [0.3, 0.25, 0], [-0.3, 0.25, 0]], np.float64)
    with pytest.raises(gw.ConfigError, match="flood.table_outline"):
        gw.Flood(level_m=0.02, table_outline="covered").prepare(patchy_table_scene(outline), [], seed=0)
    with pytest.raises(gw.ConfigError, match="flood.table_outline"):
        gw.Flood(table_outline="alpha")
    for bad in (0.0, 1e4, float("nan")):
        with pytest.raises(gw.ConfigError, match="flood.table_outline_close"):
            gw.Flood(table_outline="covered", table_outline_close=bad)
