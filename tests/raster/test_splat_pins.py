"""Splat raster pins: the fast path's buffers on a seeded random model, recorded on the code of
session 11's start (/work/wt/base11: main before the packed rows, 9188466) and compared bit for
bit, so "bit-identical" claims on raster/** are checked in seconds (review L5 of s11-splat).

The references in tests/data/splat_raster_pins.npz were written by running this file as a
script on that code: `PYTHONPATH=/work/wt/base11 python3 tests/raster/test_splat_pins.py --record`
(3000 Gaussians of SH degree 3 at 37 x 23, fov 90 (odd tiles, off-image footprints), with and
without a scene depth, and the joint pass with 400 drops). A change meant to alter these images
records new references in its own commit, saying why."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REF = Path(__file__).resolve().parents[1] / "data" / "splat_raster_pins.npz"


def _inputs():
    from geoweather.cameras import Camera
    from geoweather.raster.gaussians import Gaussians
    from geoweather.raster.splats import SplatModel

    rng = np.random.default_rng(1234)
    n = 3000
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    model = SplatModel(rng.uniform(-1.5, 1.5, (n, 3)), np.exp(rng.uniform(-4.0, -1.0, (n, 3))), q,
                       rng.uniform(0.003, 1.0, n), 0.4 * rng.normal(size=(n, 16, 3)))
    cam = Camera.look_at([0.2, -3.0, 0.3], [0.0, 0.0, 0.0], width=37, height=23, fov_y_deg=90.0)
    depth = rng.uniform(2.0, 4.5, (23, 37)).astype(np.float32)
    depth[:, :9] = np.inf
    m = 400
    drops = Gaussians.from_numpy(rng.uniform(-1.5, 1.5, (m, 3)), rng.uniform(0.01, 0.08, (m, 3)),
                                 np.tile([1.0, 0, 0, 0], (m, 1)), rng.uniform(0.2, 0.9, m), rng.uniform(0.1, 0.9, (m, 3)))
    return model, cam, depth, drops


def render() -> dict[str, np.ndarray]:
    from geoweather.raster.splats import rasterize_splats, rasterize_splats_with_particles

    model, cam, depth, drops = _inputs()
    out = {}
    for name, sd in (("free", None), ("depth", depth)):
        img = rasterize_splats(model, cam, scene_depth=sd)
        for k in ("rgb", "alpha", "depth", "median_depth"):
            out[f"{name}_{k}"] = getattr(img, k)
    j = rasterize_splats_with_particles(model, cam, drops, scene_depth=depth, particle_depth=depth)
    for k in ("rgb", "alpha", "depth", "median_depth"):
        out[f"joint_splat_{k}"] = getattr(j.splat, k)
    out["joint_own_alpha"] = j.own_alpha
    for k in ("color", "alpha", "depth"):
        out[f"joint_layer_{k}"] = getattr(j.layer, k)
    return out


@pytest.mark.parametrize("joint", [False, True])
def test_splat_raster_buffers_are_bit_identical_to_the_recorded_ones(joint):
    ref = np.load(REF)
    got = render()
    keys = [k for k in ref.files if k.startswith("joint") == joint]
    assert keys and set(ref.files) == set(got)
    for k in keys:
        assert got[k].dtype == ref[k].dtype and got[k].shape == ref[k].shape, k
        assert np.array_equal(got[k], ref[k], equal_nan=True), k
    assert ref["free_alpha"].max() > 0.5 and np.isfinite(ref["joint_layer_depth"]).any()  # something is pinned


if __name__ == "__main__" and "--record" in sys.argv:
    np.savez_compressed(REF, **render())
    print("recorded", REF)
