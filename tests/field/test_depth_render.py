"""The extraction's depth render of a voxel-grid field: the fused numba pass (march, grid read,
stop at the crossing) against the torch reference (march, every sample queried, composite)."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from geoweather.cameras import Camera
from geoweather.field.pipeline import render_median_depth
from geoweather.field.train import build_bundle, with_model
from geoweather.field.voxel import VoxelConfig
from tests.field.conftest import BOX_CONFIG

AABB = np.array([[-1.0, -0.5, 0.0], [1.0, 0.5, 0.8]])
SMALL = VoxelConfig(stages=(6**3, 9**3, 14**3), upsample_at=(3, 6), n_features=5, hidden=8, embedding_dim=2,
                    tv_vertices=256, occupancy_resolution=10)


def _bundle(seed: int, *, mean: float = 8.0):
    bundle = build_bundle(replace(with_model(BOX_CONFIG, "grid"), voxel=SMALL), AABB, 3)
    f = bundle.field
    f.upsample_to(len(SMALL.stages) - 1)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        f.density_grid.copy_(torch.randn(f.density_grid.shape, generator=g) * 3.0 + mean)
    occ = bundle.occupancy
    occ.mask.copy_(torch.rand(occ.mask.shape, generator=g) < 0.7)  # some cells known empty
    f.eval()
    return bundle


CAMERAS = {
    "outside": Camera.look_at([2.5, -1.5, 1.4], [0, 0, 0.4], width=40, height=30, fov_y_deg=25.0),
    "inside_the_box": Camera.look_at([0.2, 0.1, 0.4], [-1, 0, 0.4], width=24, height=18, fov_y_deg=90.0),
    "grazing_the_top": Camera.look_at([-2.5, 0.0, 0.81], [2.5, 0.0, 0.79], width=32, height=8, fov_y_deg=10.0),
    "looking_away": Camera.look_at([2.5, 0.0, 0.4], [5.0, 0.0, 0.4], width=8, height=6, fov_y_deg=40.0),
}


@pytest.mark.parametrize("where", sorted(CAMERAS))
@pytest.mark.parametrize("seed", [0, 1])
def test_fused_depth_render_matches_the_reference(where, seed):
    """Same sky (inf) pixels and the same depth to float rounding (float64 vs float32 sums of
    optical depth): within 1e-5 relative everywhere."""
    bundle = _bundle(seed)
    cam = CAMERAS[where]
    ref = render_median_depth(bundle, cam, fused=False)
    fast = render_median_depth(bundle, cam, fused=True)
    np.testing.assert_array_equal(np.isinf(fast), np.isinf(ref))
    ok = np.isfinite(ref)
    np.testing.assert_allclose(fast[ok], ref[ok], rtol=1e-5, atol=1e-6)
    if where == "looking_away":
        assert not ok.any()
    elif where != "grazing_the_top":
        assert 0.05 < ok.mean() < 1.0  # both sky and surface: the test is not vacuous


def test_fused_depth_render_of_an_empty_and_a_solid_field():
    """A field transparent everywhere is all sky; one opaque everywhere crosses 1/2 in the first
    sample a ray has in an occupied cell, as the reference does."""
    for mean, sky in ((-60.0, True), (60.0, False)):
        bundle = _bundle(0, mean=mean)
        with torch.no_grad():
            bundle.field.density_grid.fill_(mean)
        cam = CAMERAS["outside"]
        ref = render_median_depth(bundle, cam, fused=False)
        fast = render_median_depth(bundle, cam, fused=True)
        assert np.isinf(fast).all() == sky
        np.testing.assert_array_equal(np.isinf(fast), np.isinf(ref))
        ok = np.isfinite(ref)
        np.testing.assert_allclose(fast[ok], ref[ok], rtol=1e-5, atol=1e-6)


def test_a_field_with_its_fast_kernels_off_renders_depth_with_the_reference(monkeypatch):
    """`VoxelField.fast` False means the torch reference everywhere: the fused pass is not taken."""
    import geoweather.field._march_kernels as mk

    bundle = _bundle(0)
    bundle.field.fast = False
    cam = CAMERAS["outside"]
    ref = render_median_depth(bundle, cam, fused=False)

    def refused(*a, **k):
        raise AssertionError("the fused depth pass ran with field.fast off")

    monkeypatch.setattr(mk, "median_depth_voxel", refused)
    depth = render_median_depth(bundle, cam, fused=True)
    np.testing.assert_array_equal(depth, ref)
    assert np.isfinite(depth).any()


@pytest.mark.parametrize("where", sorted(CAMERAS))
def test_fused_exit_transmittance_matches_the_reference(where):
    """The transmittance where a ray leaves the box (what the outer shell is seen through): the
    fused pass and the reference agree, 1/2 on rays that cross, in (1/2, 1] on the others, and
    a thin field (most rays do not cross) leaves it strictly between."""
    bundle = _bundle(3, mean=-6.0)
    cam = CAMERAS[where]
    d_ref, t_ref = render_median_depth(bundle, cam, fused=False, transmittance=True)
    d_fast, t_fast = render_median_depth(bundle, cam, fused=True, transmittance=True)
    np.testing.assert_array_equal(np.isinf(d_fast), np.isinf(d_ref))
    np.testing.assert_allclose(t_fast, t_ref, rtol=1e-5, atol=1e-6)
    assert np.all(t_ref[np.isfinite(d_ref)] == 0.5)
    sky = np.isinf(d_ref)
    assert np.all((t_ref[sky] > 0.5) & (t_ref[sky] <= 1.0))
    if where == "outside":
        assert sky.any() and (t_ref[sky] < 0.999).any()  # not vacuous: some rays dimmed without crossing
