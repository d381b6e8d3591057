"""The outer shell's surface in the extraction: a wall past the box that only the shell renders
joins the mesh (`ExtractConfig.outer_samples`), at the shell's depth; None keeps the box's alone."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.field.extract import ExtractConfig, extract_mesh, outer_box
from geoweather.field.outer import OuterConfig, OuterField
from geoweather.field.train import build_bundle, with_model
from tests.field.conftest import BOX_CONFIG
from tests.field.test_depth_render import SMALL

AABB = np.array([[-1.0, -0.5, 0.0], [1.0, 0.5, 0.8]])
WALL_X = 2.5


class _Wall(OuterField):
    """A shell opaque past the plane x = WALL_X (density 200 per unit), empty before it."""

    def forward(self, x, view):
        return torch.where(x[:, 0] >= WALL_X, torch.full_like(x[:, 0], 200.0), torch.zeros_like(x[:, 0])), torch.zeros_like(x)


def _bundle():
    bundle = build_bundle(replace(with_model(BOX_CONFIG, "grid"), voxel=SMALL), AABB, 3)
    f = bundle.field
    f.upsample_to(len(SMALL.stages) - 1)
    with torch.no_grad():
        f.density_grid.fill_(-30.0)  # the box's field transparent everywhere
    f.eval()
    bundle.outer = _Wall(OuterConfig(), AABB)
    return bundle


CAMS = [Camera.look_at([0.0, y, 0.4], [WALL_X, 0.6 * y, z], width=24, height=18, fov_y_deg=50.0)
        for y, z in [(-0.3, 0.2), (0.0, 0.4), (0.3, 0.6), (0.1, 0.1)]]
CONFIG = ExtractConfig(max_resolution=24, min_views=1, field_oversample=None, outer_resolution=48, outer_samples=32, outer_min_views=1)


def test_a_wall_past_the_box_only_the_shell_renders_joins_the_mesh():
    mesh, stats = extract_mesh(_bundle(), CONFIG, cameras=CAMS, metres_per_unit=1.0, semantics=False)
    assert stats["outer_pixels"] == sum(round(c.width * 0.5) * round(c.height * 0.5) for c in CAMS)  # every pixel the shell's (at outer_depth_scale)
    assert len(mesh.faces) > 100
    voxel = stats["outer_voxel_m"]
    # On the plane, within the shell's depth error (32 samples even in disparity from the box exit
    # at x = 1: ~0.05 units at 2.5) and a voxel of marching cubes.
    assert np.abs(mesh.vertices[:, 0] - WALL_X).max() < 0.08 + voxel
    assert np.ptp(mesh.vertices[:, 1]) > 1.0 and np.ptp(mesh.vertices[:, 2]) > 0.8  # a sheet, not a sliver


def test_without_outer_samples_the_box_s_surface_is_all_there_is():
    mesh, stats = extract_mesh(_bundle(), replace(CONFIG, outer_samples=None), cameras=CAMS, metres_per_unit=1.0,
                               semantics=False)
    assert len(mesh.faces) == 0 and "outer_pixels" not in stats


def test_a_shell_that_renders_nothing_adds_nothing():
    bundle = _bundle()
    bundle.outer = OuterField(replace(OuterConfig(), density_bias=-40.0), AABB)  # transparent shell
    mesh, stats = extract_mesh(bundle, CONFIG, cameras=CAMS, metres_per_unit=1.0, semantics=False)
    assert stats["outer_pixels"] == 0 and len(mesh.faces) == 0


def test_the_shell_s_surface_is_off_by_default_and_on_with_the_cli_flag(tmp_path):
    """Review L3: the flag's wiring, through the CLI's own parser and checks."""
    from geoweather.cli import build_parser
    from geoweather.field.cli import OUTER_SAMPLES, _check_args

    assert ExtractConfig().outer_samples is None and OUTER_SAMPLES >= 1
    for flags, want in (([], None), (["--extract-outer"], OUTER_SAMPLES)):
        args = build_parser().parse_args(["reconstruct", str(tmp_path), "--out", str(tmp_path / "run"), *flags])
        assert _check_args(args, tmp_path / "run").outer_samples == want


def test_a_surface_only_one_view_sees_is_not_meshed_with_outer_min_views_2():
    """One camera alone: every outer voxel has one observation; at outer_min_views 2 that is no
    surface (one view's guess of the shell's depth), at 1 the wall is there."""
    one = CAMS[:1]
    assert len(extract_mesh(_bundle(), CONFIG, cameras=one, metres_per_unit=1.0, semantics=False)[0].faces) > 0
    mesh, _ = extract_mesh(_bundle(), replace(CONFIG, outer_min_views=2), cameras=one, metres_per_unit=1.0, semantics=False)
    assert len(mesh.faces) == 0


def test_the_outer_box_ignores_a_few_far_pixels():
    """Percentiles per axis: one pixel at 1000 units does not stretch the box; 0 takes every point."""
    cam = Camera.look_at([0.0, 0.0, 0.4], [WALL_X, 0.0, 0.4], width=20, height=20, fov_y_deg=40.0)
    z = np.full((20, 20), 2.0, np.float32)
    z[3, 4] = 1000.0
    box = outer_box(AABB, [cam], [z], 2.0)
    assert box[1, 0] == pytest.approx(2.0, abs=1e-4)  # the z-depth 2 plane, not the far pixel
    assert np.all(box[0] <= AABB[0]) and np.all(box[1] >= AABB[1])
    assert outer_box(AABB, [cam], [z], 0.0)[1, 0] > 900
    assert outer_box(AABB, [cam], [np.full((20, 20), np.inf, np.float32)], 2.0) is None


@pytest.mark.parametrize("bad", [{"outer_samples": 0}, {"outer_min_views": 0}, {"outer_resolution": 4}, {"outer_depth_scale": 0.0}, {"outer_depth_scale": 1.5}, {"outer_box_percentile": 50.0}])
def test_bad_outer_knobs_are_refused(bad):
    from geoweather.config import ConfigError

    with pytest.raises(ConfigError, match="extract.outer_"):
        ExtractConfig(**bad)


def test_the_shell_s_depth_at_the_fused_size_finds_the_same_wall():
    """outer_depth_scale 1 (the fused views' own size) against the default half: the same plane."""
    a, sa = extract_mesh(_bundle(), replace(CONFIG, outer_depth_scale=1.0), cameras=CAMS, metres_per_unit=1.0, semantics=False)
    assert sa["outer_pixels"] == sum(c.width * c.height for c in CAMS)
    assert np.abs(np.median(a.vertices[:, 0]) - WALL_X) < 0.08 + sa["outer_voxel_m"]


class _NearAndFar(OuterField):
    """The wall at x = WALL_X where y < 0, a background at x = FAR where y >= 0."""

    FAR = 20.0

    def forward(self, x, view):
        near = (x[:, 1] < 0.0) & (x[:, 0] >= WALL_X)
        far = (x[:, 1] >= 0.0) & (x[:, 0] >= self.FAR)
        return torch.where(near | far, torch.full_like(x[:, 0], 200.0), torch.zeros_like(x[:, 0])), torch.zeros_like(x)


def test_a_far_background_on_part_of_the_views_keeps_the_near_wall_with_outer_max_distance():
    """Review M1: one uniform outer grid over every shell depth; a background 20 units out on half
    the views stretched it (voxel 0.08 -> 0.63) and left the near wall a few vertices. Capped at 5
    box sizes (10 units) the far depths are dropped and the near wall is meshed as it is alone
    (the background never crossed)."""
    def near_wall(config, far=20.0):
        b = _bundle()
        b.outer = _NearAndFar(OuterConfig(), AABB)
        b.outer.FAR = far
        mesh, stats = extract_mesh(b, replace(config, outer_min_views=2), cameras=CAMS, metres_per_unit=1.0, semantics=False)
        v = np.asarray(mesh.vertices)
        return v[v[:, 0] < 5.0], stats

    uncapped, _ = near_wall(replace(CONFIG, outer_max_distance=float("inf")))
    capped, stats = near_wall(replace(CONFIG, outer_max_distance=5.0))
    alone, _ = near_wall(replace(CONFIG, outer_max_distance=float("inf")), far=1e9)
    assert len(uncapped) < 100 and len(alone) > 300
    np.testing.assert_array_equal(capped, alone)
    assert np.asarray(stats["outer_box"])[1][0] < 5.0  # the grid spans the near wall only


def test_outer_max_distance_is_checked():
    with pytest.raises(ConfigError, match="extract.outer_max_distance"):
        ExtractConfig(outer_max_distance=0.0)
    with pytest.raises(ConfigError, match="extract.outer_max_distance"):
        ExtractConfig(outer_max_distance=float("nan"))


def test_the_shell_s_surface_takes_what_the_extraction_budget_leaves():
    """Review M2: the shell's step ran outside --extract-seconds. With the budget spent on the
    box's fusion (4 views forced by min_views) it takes outer_min_views of them and says so; with
    no budget every fused view."""
    spent = replace(CONFIG, min_views=4, outer_min_views=2, max_seconds=1e-3)
    mesh, stats = extract_mesh(_bundle(), spent, cameras=CAMS, metres_per_unit=1.0, semantics=False)
    assert stats["views_fused"] == 4 and stats["outer_views"] == 2 and stats["outer_views_planned"] == 4
    assert any("shell's surface from 2 of the 4" in w for w in stats["warnings"])
    _, free = extract_mesh(_bundle(), replace(spent, max_seconds=None), cameras=CAMS, metres_per_unit=1.0, semantics=False)
    assert free["outer_views"] == 4 and not any("shell" in w for w in free.get("warnings", []))
