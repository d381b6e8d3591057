"""Sparse points for the scene box of a capture without depth (`field.sparse`, `train.scene_box`)."""
from pathlib import Path

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.field.sparse import SparseConfig, neighbour_pairs, points_box, sparse_points
from geoweather.field.train import TrainConfig, field_box

FOX = Path("/work/shared/realdata/fox")


def _textured_wall(cameras, x_wall: float = 0.0, seed: int = 0) -> list[np.ndarray]:
    """sRGB codes of the plane x = x_wall, textured with random blobs (what ORB finds), seen by
    pinhole `cameras` (pixel centres at +0.5, as the cameras' rays)."""
    rng = np.random.default_rng(seed)
    tex = (rng.random((256, 256)) * 255).astype(np.float32)
    import cv2

    tex = cv2.GaussianBlur(tex, (0, 0), 1.5)
    tex = (255 * (tex - tex.min()) / (tex.max() - tex.min())).astype(np.uint8)
    out = []
    for cam in cameras:
        o, d = cam.rays()
        d = d.reshape(-1, 3)
        t = (x_wall - o[0]) / d[:, 0]
        p = o + t[:, None] * d
        u = np.clip(((p[:, 1] + 2) / 4 * 255).round().astype(int), 0, 255)
        v = np.clip(((p[:, 2] + 2) / 4 * 255).round().astype(int), 0, 255)
        g = tex[v, u].reshape(cam.height, cam.width)
        out.append(np.repeat(g[..., None], 3, axis=2))
    return out


def _wall_cameras(n: int = 6) -> list[Camera]:
    return [Camera.look_at([3.0, -0.6 + 1.2 * i / (n - 1), 0.2 * (i % 2)], [0.0, 0.0, 0.0], width=320, height=240, fov_y_deg=50)
            for i in range(n)]


def test_triangulated_points_lie_on_the_wall():
    """Points from the matches of a textured plane lie on it: the cameras' projection agrees with
    OpenCV's triangulation (a flipped axis or a wrong focal length puts them metres off). Between
    neighbours 0.24 m apart at 3 m, one pixel of disparity is ~0.15 m of depth: the median is held
    to a third of that, the mean (a bias) to a tenth."""
    cams = _wall_cameras()
    pts = sparse_points(cams, _textured_wall(cams))
    assert len(pts) > 300
    assert np.median(np.abs(pts[:, 0])) < 0.05 and abs(np.mean(np.clip(pts[:, 0], -0.5, 0.5))) < 0.015
    box = points_box(pts)
    assert box[0, 0] < 0 < box[1, 0] and box[1, 0] - box[0, 0] < 0.6


def test_textureless_capture_has_no_points_and_keeps_the_dataset_box():
    from geoweather.field.train import scene_box
    from geoweather.io.dataset import PosedImages

    cams = _wall_cameras()
    flat = [np.full((c.height, c.width, 3), 128, np.uint8) for c in cams]
    pts = sparse_points(cams, flat)
    assert len(pts) == 0 and points_box(pts) is None
    given = np.array([[-1.0, -2.0, -2.0], [1.0, 2.0, 2.0]])
    ds = PosedImages(tuple(cams), [c.astype(np.float32) / 255 for c in flat], tuple(Path(f"{i}.png") for i in range(len(cams))),
                     aabb=given)
    assert np.array_equal(scene_box(ds, list(range(len(cams))), sparse=pts), given)


def test_sparse_box_is_clipped_to_the_dataset_box():
    from geoweather.field.train import scene_box
    from geoweather.io.dataset import PosedImages

    cams = _wall_cameras()
    codes = _textured_wall(cams)
    pts = sparse_points(cams, codes)
    given = np.array([[0.0, -2.0, -2.0], [1.0, 2.0, 2.0]])  # cuts the wall's box at x = 0
    ds = PosedImages(tuple(cams), [c.astype(np.float32) / 255 for c in codes], tuple(Path(f"{i}.png") for i in range(len(cams))),
                     aabb=given)
    box = scene_box(ds, list(range(len(cams))), sparse=pts)
    assert box[0, 0] == 0.0 and (box[1] <= given[1]).all() and box[1, 0] < 0.5


def test_neighbour_pairs_skip_cameras_facing_away():
    a = Camera.look_at([0, 0, 0], [1, 0, 0], width=8, height=8)
    b = Camera.look_at([0, 0.1, 0], [1, 0.1, 0], width=8, height=8)
    c = Camera.look_at([0, 0.05, 0], [-1, 0.05, 0], width=8, height=8)  # nearest to both, facing back
    assert neighbour_pairs([a, b, c], 2) == [(0, 1)]


def test_too_few_points_give_no_box():
    assert points_box(np.zeros((10, 3)), SparseConfig(min_points=11)) is None


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), True, "0.5"])
def test_a_bad_support_max_growth_is_a_one_line_error(bad):
    """Final read X7: a negative share shrank or inverted the grown box without a word."""
    from geoweather.config import ConfigError

    with pytest.raises(ConfigError, match="^sparse.support_max_growth"):
        SparseConfig(support_max_growth=bad)


@pytest.mark.skipif(not (FOX / "transforms.json").exists(), reason="the fox capture is not here")
def test_fox_box_is_a_fraction_of_its_aabb_scale_cube():
    """The fox (downscale 8, ~0.5 s of ORB): its box lies inside instant-ngp's aabb_scale cube at a
    tenth of its volume or less, away from the cameras, and holds the point the cameras look at."""
    from geoweather.field.train import scene_box
    from geoweather.io.dataset import load_dataset

    ds = load_dataset(FOX, downscale=8)
    cams = list(ds.cameras)
    pts = sparse_points(cams, list(ds.images.codes))
    box = scene_box(ds, list(range(len(cams))), sparse=pts)
    assert (box[0] >= ds.aabb[0]).all() and (box[1] <= ds.aabb[1]).all()
    assert np.prod(box[1] - box[0]) < 0.1 * np.prod(ds.aabb[1] - ds.aabb[0])
    a = sum(np.eye(3) - np.outer(c.forward, c.forward) for c in cams)
    b = sum((np.eye(3) - np.outer(c.forward, c.forward)) @ c.origin for c in cams)
    look = np.linalg.solve(a, b)
    assert (box[0] < look).all() and (look < box[1]).all()
    inside = [(box[0] < c.origin).all() and (c.origin < box[1]).all() for c in cams]
    assert sum(inside) <= len(cams) // 10


def test_points_too_few_for_a_box_set_no_near_bound_and_the_log_says_so():
    """A flat (textureless) capture triangulates nothing: the box falls back to the dataset's,
    the march keeps its default near bound, and the log names the fallback."""
    from geoweather.field.train import TrainConfig, field_box
    from geoweather.io.dataset import PosedImages

    cams = _wall_cameras()
    flat = [np.full((c.height, c.width, 3), 128, np.uint8) for c in cams]
    given = np.array([[-1.0, -2.0, -2.0], [1.0, 2.0, 2.0]])
    ds = PosedImages(tuple(cams), [c.astype(np.float32) / 255 for c in flat], tuple(Path(f"{i}.png") for i in range(len(cams))),
                     aabb=given)
    said = []
    aabb, march, _ = field_box(ds, list(range(len(cams))), TrainConfig(), log=said.append)
    assert np.array_equal(aabb, given)
    assert march.near_m == 0.05  # resolve_march's default, not half the depth of stray points
    assert any("bound no box" in line and "the dataset's box" in line for line in said)


def _book_on_table_points(seed: int = 0):
    """What a COLMAP model of a 0.24 x 0.18 x 0.06 m book on a wooden table holds (the bible's):
    points on the table over the 1.0 x 0.8 m the views see round the book, and on the book's
    cover; a phone ringed 0.42 m above the table, 0.25 m out, looking down at the book (62 deg).
    -> (points (N, 3), c2w (8, 4, 4)), z up."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.5, 0.5, 350), rng.uniform(-0.4, 0.4, 350), np.zeros(350)]
    table = table[(np.abs(table[:, 0]) > 0.12) | (np.abs(table[:, 1]) > 0.09)]  # the book hides the table under it
    cover = np.c_[rng.uniform(-0.12, 0.12, 300), rng.uniform(-0.09, 0.09, 300), np.full(300, 0.06)]
    az = np.linspace(0, 2 * np.pi, 8, endpoint=False) + 0.3
    c2w = np.stack([Camera.look_at([0.25 * np.cos(a), 0.25 * np.sin(a), 0.42], [0.0, 0.0, 0.03], width=64, height=48).c2w
                    for a in az])
    return np.concatenate([table, cover]), c2w


def test_the_box_holds_the_table_the_cameras_look_down_at_round_the_object():
    """The support's points (the table round the book, not its cover alone) bound the box, grown
    along its normal toward the cameras by the margin; across it the box ends where the table was seen."""
    from geoweather.field.sparse import seen_support_box

    pts, c2w = _book_on_table_points()
    seen = seen_support_box(pts, c2w)
    assert seen.box is not None and seen.inliers >= 300 and "under the cameras' look-at point" in seen.why
    np.testing.assert_allclose(seen.normal, [0, 0, 1], atol=1e-3)
    assert (seen.box[0] <= [-0.48, -0.38, 0.0]).all() and (seen.box[1] >= [0.48, 0.38, 0.09]).all()
    assert (seen.box[1] - seen.box[0])[:2].max() < 1.01  # across the table: where it was seen, no margin


def _inlier_distance(points):
    from geoweather.geometry import scene_frame as sf

    return sf.RANSAC_REL_DISTANCE * sf.extent(points)


def test_nothing_of_the_box_lies_more_than_the_inlier_distance_under_the_table():
    """Review table-4: grown both ways along the normal, the box held a slab under the bible's
    table that its field filled with fuzz. Toward the cameras only: under the table (z = 0) the
    support's box, and the field's box grown by it, end within RANSAC's inlier distance."""
    from geoweather.field.sparse import seen_support_box

    pts, c2w = _book_on_table_points()
    dist = _inlier_distance(pts)
    seen = seen_support_box(pts, c2w)
    assert -dist <= seen.box[0, 2] <= 0.0
    ds, train = _book_dataset(pts, c2w)
    box = field_box(ds, train, TrainConfig(support_box=True))
    grown = box.aabb
    assert -dist <= grown[0, 2] <= 0.0 and grown[1, 2] > 0.06  # the book's cover inside it
    assert box.support is not None and box.support.stood_on  # setup carves under it (a tilted table's wedge)


def _floor_round_the_table(seed: int = 0, n: int = 200) -> np.ndarray:
    """A floor 0.75 m under the table, seen round it out to +-2.5 m (final read A1's case)."""
    rng = np.random.default_rng(seed)
    floor = np.c_[rng.uniform(-2.5, 2.5, 4 * n), rng.uniform(-2.5, 2.5, 4 * n), np.full(4 * n, -0.75)]
    return floor[(np.abs(floor[:, 0]) > 0.5) | (np.abs(floor[:, 1]) > 0.4)][:n]  # the table hides the floor under it


def test_a_table_over_a_seen_floor_gives_the_table_not_the_floor():
    """Final read A1: the floor round the table passes the same rules (below the cameras, facing
    up, looked down at); the union of both grew the box from the table's 0.98 m to the room's 4.8 m.
    The support is the one plane under the point the cameras' view axes meet: the table."""
    from geoweather.field.sparse import seen_support_box

    pts, c2w = _book_on_table_points()
    seen = seen_support_box(np.concatenate([pts, _floor_round_the_table()]), c2w)
    assert seen.box is not None and seen.inliers < 400  # the table's points (about 330), not the floor's
    assert (seen.box[0] <= [-0.48, -0.38, 0.0]).all() and (seen.box[1] >= [0.48, 0.38, 0.09]).all()
    assert (seen.box[1] - seen.box[0]).max() < 1.01 and seen.box[0, 2] > -0.01  # no floor in it


def test_an_objects_own_top_lain_on_never_cuts_the_box():
    """Review table-2 (session 16): a textureless table (10 points, too few for a plane) under a
    textured book whose views aim at its cover: the one candidate is the cover, which the look-at
    point lies on. It may grow the box (toward the cameras) but never ends it under itself: the
    book's body and the table stay in the box, and setup carves nothing under the cover."""
    from geoweather.field.train import support_grown_box

    rng = np.random.default_rng(2)
    cover = np.c_[rng.uniform(-0.12, 0.12, 300), rng.uniform(-0.09, 0.09, 300), np.full(300, 0.06)]
    edge = np.c_[rng.uniform(-0.12, 0.12, 60), np.full(60, -0.09), rng.uniform(0.0, 0.06, 60)]  # its front edge
    table = np.c_[rng.uniform(-0.5, 0.5, 10), rng.uniform(-0.4, 0.4, 10), np.zeros(10)]
    az = np.linspace(0, 2 * np.pi, 8, endpoint=False) + 0.3
    c2w = np.stack([Camera.look_at([0.25 * np.cos(a), 0.25 * np.sin(a), 0.42], [0.0, 0.0, 0.06], width=64, height=48).c2w
                    for a in az])
    ds, train = _book_dataset(np.concatenate([cover, edge, table]), c2w, scale=1.0)
    book = np.array([[-0.14, -0.11, -0.01], [0.14, 0.11, 0.07]])  # the sparse box round the book
    said = []
    box, support = support_grown_box(ds, train, book, log=said.append)
    assert support is None  # lain on, not stood on: nothing to carve under
    assert (box[0] <= book[0]).all() and (box[1] >= book[1]).all()
    assert not any("ended under" in line for line in said)


def test_a_support_far_wider_than_the_box_is_cut_and_the_log_says_so():
    """A support seen far round the subject (a floor all round it) grows each face by at most
    `support_max_growth` of the box's longest side, with one line saying it was cut."""
    from geoweather.field.sparse import SparseConfig

    pts, c2w = _book_on_table_points()
    wide = np.concatenate([pts[pts[:, 2] > 0.03], pts[pts[:, 2] < 0.03] * [30.0, 30.0, 1.0]])  # a 30 x 24 m table
    ds, train = _book_dataset(wide, c2w)
    base = field_box(ds, train, TrainConfig()).aabb
    said = []
    grown = field_box(ds, train, TrainConfig(support_box=True), log=said.append).aabb
    reach = SparseConfig().support_max_growth * (base[1] - base[0]).max()
    np.testing.assert_allclose(grown[:, :2], np.stack([base[0] - reach, base[1] + reach])[:, :2])
    assert sum("cut there" in line for line in said) == 1


def test_a_capture_with_no_qualifying_plane_keeps_its_box_and_says_why():
    """No plane the cameras look down at (a wall only, the bust's model), or no points at all:
    the box is the one the cameras give, and one line says why it did not grow."""
    rng = np.random.default_rng(1)
    wall = np.c_[rng.uniform(-1, 1, 400), np.full(400, 1.0), rng.uniform(-1, 0.5, 400)]
    down = np.stack([Camera.look_at([x, -1.0, 1.0], [0.0, 1.0, -0.5], width=64, height=48).c2w for x in np.linspace(-1, 1, 8)])
    for points, why in ((wall, "no plane of its points"), (None, "the dataset has no triangulated points")):
        ds, train = _book_dataset(points, down)
        said = []
        kept = field_box(ds, train, TrainConfig(support_box=True), log=said.append).aabb
        np.testing.assert_array_equal(kept, field_box(ds, train, TrainConfig())[0])
        lines = [line for line in said if "--support-box" in line]
        assert len(lines) == 1 and lines[0].startswith(f"--support-box: box not grown: {why}")


def test_level_cameras_or_walls_alone_get_no_support_box():
    """Cameras held level over a floor (a street, a room: the flood's water there is a far-field plane
    that needs no faces) and cameras looking down at a wall only (the bust's model) grow no box."""
    from geoweather.field.sparse import seen_support_box

    rng = np.random.default_rng(1)
    floor = np.c_[rng.uniform(-3, 3, 400), rng.uniform(-3, 3, 400), np.zeros(400)]
    level = np.stack([Camera.look_at([x, -4.0, 1.6], [0.0, 0.0, 1.4], width=64, height=48).c2w for x in np.linspace(-2, 2, 8)])
    assert seen_support_box(floor, level).why.startswith("no plane of its points")  # the poses tell up (not a line)
    wall = np.c_[rng.uniform(-1, 1, 400), np.full(400, 1.0), rng.uniform(-1, 0.5, 400)]
    down = np.stack([Camera.look_at([x, -1.0, 1.0], [0.0, 1.0, -0.5], width=64, height=48).c2w for x in np.linspace(-1, 1, 8)])
    assert seen_support_box(wall, down).why.startswith("no plane of its points")
    assert seen_support_box(None, down).box is None and seen_support_box(wall[:10], down).box is None


def _book_dataset(points, c2w, scale: float = 10.0):
    """A PosedImages of flat images (no ORB points: the box is the cameras') over `points` and
    `c2w` scaled to units of 1 / scale m (a COLMAP model's arbitrary unit) -> (ds, train)."""
    from geoweather.io.dataset import PosedImages

    c2w = np.array(c2w, np.float64)
    c2w[:, :3, 3] *= scale
    cams = tuple(Camera(40.0, 40.0, 32.0, 24.0, 64, 48, c) for c in c2w)
    flat = [np.full((48, 64, 3), 128, np.uint8) for _ in cams]
    ds = PosedImages(cams, [f.astype(np.float32) / 255 for f in flat], tuple(Path(f"{i}.png") for i in range(len(cams))),
                     points=None if points is None else scale * np.asarray(points))
    return ds, list(range(len(cams)))


def test_the_field_box_grows_to_the_seen_support_and_the_log_says_so():
    """field_box on a dataset with points (a COLMAP model's), in units of 10 cm: the table is in the
    box and the log names the growth; with support_box False, or without points (instant-ngp), the
    box is the one the cameras give (no ORB points on flat images), which misses the table; a box
    the dataset states bounds the growth."""
    from dataclasses import replace

    pts, c2w = _book_on_table_points()
    ds, train = _book_dataset(pts, c2w)
    said = []
    grown = field_box(ds, train, TrainConfig(support_box=True), log=said.append).aabb
    assert (grown[0] <= [-4.8, -3.8, 0.0]).all() and (grown[1] >= [4.8, 3.8, 0.6]).all()
    assert any("grown to hold the support" in line for line in said)
    for kept in (field_box(ds, train, TrainConfig())[0], field_box(replace(ds, points=None), train, TrainConfig(support_box=True))[0]):
        assert kept[0, 2] > 0.0  # the cameras' box: the table (z = 0) outside it
        assert (kept[1] <= grown[1]).all() and (kept[0, :2] >= grown[0, :2]).all()
    stated = np.array([[-1.5, -1.2, -0.1], [1.5, 1.2, 0.8]])
    bounded = field_box(replace(ds, aabb=stated), train, TrainConfig(support_box=True)).aabb
    np.testing.assert_array_equal(bounded[:, :2], stated[:, :2])  # a bound: the table goes on past it
    assert bounded[1, 2] == stated[1, 2] and bounded[0, 2] == pytest.approx(0.0, abs=1e-9)  # ends under it at the table


# --- field.json's "sfm_support": the scene frame's ground from the capture's own points -------------
def _colmap_of(tmp_path, c2w, points, name="model"):
    """A COLMAP text model of cameras `c2w` (OpenCV) and `points` -> its folder."""
    from geoweather.io.colmap import camera_to_colmap, write_model

    entries = [camera_to_colmap(Camera(40.0, 40.0, 32.0, 24.0, 64, 48, m), k + 1, k + 1, f"{k:03d}.png")
               for k, m in enumerate(c2w)]
    folder = tmp_path / name
    write_model(folder, [e[0] for e in entries], [e[1] for e in entries], binary=False, points=points)
    return folder


def test_the_support_record_round_trips_and_the_dataset_gives_the_same_plane(tmp_path):
    """field.json's record (`support_record`) reads back (`seen_plane`) as the plane, counts and
    points it was made of; a run recorded before it (no key) gets the same plane from its dataset's
    points3D read at load (`dataset_support_record`), the poses checked to be the run's."""
    from geoweather.field.sparse import dataset_support_record, seen_plane, seen_support_box, support_record

    points, c2w = _book_on_table_points()
    found = seen_support_box(points, c2w)
    rec = support_record(points, c2w)
    seen = seen_plane(rec)
    assert rec["found"] and seen.stood_on and seen.inliers == found.inliers and seen.total == len(points)
    np.testing.assert_allclose(seen.plane.normal, found.plane.normal, atol=1e-12)
    np.testing.assert_allclose(seen.points, points, atol=1e-6)
    again, why = dataset_support_record(str(_colmap_of(tmp_path, c2w, points)), c2w, c2w)
    assert why == "" and again["normal"] == pytest.approx(rec["normal"], abs=1e-9)
    assert again["offset"] == pytest.approx(rec["offset"], abs=1e-9) and again["inliers"] == rec["inliers"]


def test_a_dataset_that_moved_or_changed_poses_gives_no_support_and_says_why(tmp_path):
    from geoweather.field.sparse import dataset_support_record

    points, c2w = _book_on_table_points()
    rec, why = dataset_support_record(str(tmp_path / "gone"), c2w, c2w)
    assert rec is None and "is not there" in why
    moved = c2w.copy()
    moved[:, :3, 3] += 0.01
    rec, why = dataset_support_record(str(_colmap_of(tmp_path, moved, points)), c2w, c2w)
    assert rec is None and "not the run's cameras" in why
    folder = tmp_path / "ngp"
    folder.mkdir()
    rec, why = dataset_support_record(str(folder), c2w, c2w)  # no COLMAP model: no points, nothing to say
    assert rec == {"found": False, "why": "the dataset is no COLMAP model: it has no triangulated points"} and why == ""


def test_a_support_record_is_sampled_to_its_cap_and_none_found_says_why():
    from geoweather.field import sparse

    points, c2w = _book_on_table_points()
    rng = np.random.default_rng(3)
    many = np.concatenate([points] + [points + rng.normal(0, 1e-4, points.shape) for _ in range(7)])
    rec = sparse.support_record(many, c2w)
    assert rec["points"] == len(many) > sparse.SEEN_RECORD_POINTS == len(rec["sample"])
    none = sparse.support_record(None, c2w)
    assert none == {"found": False, "why": "the dataset has no triangulated points (a COLMAP model's points3D)"}
    assert sparse.seen_plane(none) is None


@pytest.mark.parametrize("record", [[], {"found": "yes"}, {"found": True, "normal": [0, 0, 1]},
                                    {"found": True, "normal": [0, 0, 0], "offset": 0, "distance": 0.1, "inliers": 40,
                                     "points": 50, "stood_on": True, "sample": [[0, 0, 0]]},
                                    # its sample holds no point on its plane (review table-12: a NaN frame before)
                                    {"found": True, "normal": [0, 0, 1], "offset": 0, "distance": 0.1, "inliers": 40,
                                     "points": 50, "stood_on": True, "sample": [[0, 0, 5.0]] * 50}])
def test_a_bad_support_record_is_a_one_line_error_naming_it(record):
    from geoweather.config import ConfigError
    from geoweather.field.sparse import seen_plane

    with pytest.raises(ConfigError, match=r"^run/field.json: sfm_support: [^\n]*$"):
        seen_plane(record, where="run/field.json: sfm_support")
