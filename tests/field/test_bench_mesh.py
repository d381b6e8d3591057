"""The `field-mesh` bench's measure (`bench.field.mesh_against_depth`): the share of field-opaque
pixels where the mesh misses or lies off the field's depth, on a wall of known depth."""
import numpy as np
import pytest

from geoweather.bench.field import MESH_OFF_VOXELS, mesh_against_depth
from geoweather.cameras import Camera
from geoweather.rays import RayCaster


def wall(half: float = 1.0):
    """A square wall at y = 2 of half-width `half`, and a camera at the origin looking at it."""
    v = np.array([[-half, 2, -half], [half, 2, -half], [half, 2, half], [-half, 2, half]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    return RayCaster(v, f), Camera.look_at((0, 0, 0), (0, 2, 0), width=16, height=12, fov_y_deg=40.0)


def ray_distance_to_wall(cam) -> np.ndarray:
    _, d = cam.rays()
    return (2.0 / d.reshape(cam.height, cam.width, 3)[..., 1]).astype(np.float32)


def test_a_mesh_at_the_fields_depth_is_on_it_everywhere():
    caster, cam = wall()
    m = mesh_against_depth(caster, [cam], [ray_distance_to_wall(cam)], voxel_m=0.01)
    assert m["opaque_px"] == 16 * 12 and m["off"] == 0.0 and m["miss"] == 0.0


def test_depth_past_the_voxels_counts_as_front_and_sky_pixels_do_not_count():
    caster, cam = wall()
    depth = ray_distance_to_wall(cam) + (MESH_OFF_VOXELS + 1) * 0.01  # the field 6 voxels behind the mesh
    depth[:, :4] = np.inf  # the field transparent there (sky): not a pixel to judge
    m = mesh_against_depth(caster, [cam], [depth], voxel_m=0.01)
    assert m["opaque_px"] == 12 * 12 and m["front"] == 1.0 and m["off"] == 1.0 and m["behind"] == 0.0


def test_a_hole_in_the_mesh_counts_as_a_miss():
    caster, cam = wall(half=0.2)  # the wall covers the middle of the view only
    m = mesh_against_depth(caster, [cam], [ray_distance_to_wall(cam)], voxel_m=0.01)
    assert 0.5 < m["miss"] < 1.0 and m["off"] == pytest.approx(m["miss"])


def test_no_opaque_pixel_gives_zero_shares():
    caster, cam = wall()
    m = mesh_against_depth(caster, [cam], [np.full((12, 16), np.inf, np.float32)], voxel_m=0.01)
    assert m["opaque_px"] == 0 and m["off"] == 0.0


def test_mesh_misses_counts_only_pixels_with_a_depth_and_agrees_with_the_full_measure():
    """`mesh_misses` (the shell's row): the same miss share as `mesh_against_depth`, pixels
    without a depth left out; no pixel with a depth: nothing to judge, share 0."""
    from geoweather.bench.field import mesh_misses

    caster, cam = wall(half=0.2)
    depth = ray_distance_to_wall(cam)
    depth[:, :3] = np.inf
    m = mesh_misses(caster, [cam], [depth])
    assert m["opaque_px"] == 13 * 12
    assert m["miss"] == pytest.approx(mesh_against_depth(caster, [cam], [depth], voxel_m=0.01)["miss"]) and m["miss"] > 0.5
    assert mesh_misses(caster, [cam], [np.full_like(depth, np.inf)]) == {"opaque_px": 0, "miss": 0.0}
