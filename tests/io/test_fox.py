"""instant-ngp's published fox capture, as it comes (read-only; skipped where it is absent)."""
import os
from pathlib import Path

import numpy as np
import pytest

from geoweather.io.dataset import load_dataset

FOX = Path(os.environ.get("GEOWEATHER_FOX", "/work/shared/realdata/fox"))
pytestmark = pytest.mark.skipif(not (FOX / "transforms.json").is_file(), reason="fox capture not present")


def _listing(root):
    return sorted((str(p.relative_to(root)), p.stat().st_mtime_ns) for p in root.rglob("*"))


def test_fox_loads_50_frames_with_one_warning_for_17_missing(tmp_path, capfd):
    before = _listing(FOX)
    ds = load_dataset(FOX, downscale=8, cache=tmp_path / "cache")
    err = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "17 of 67 frames have no image" in err[0]
    assert len(ds) == 50 and len(ds.skipped) == 17 and ds.downscale == 8
    # k1..p2 undistorted into a pinhole cropped to seen pixels: a little smaller than 1080/8 x 1920/8.
    for cam, codes in zip(ds.cameras, ds.images.codes):
        assert codes.shape == (cam.height, cam.width, 3) and codes.dtype == np.uint8
        assert 120 <= cam.width <= 135 and 220 <= cam.height <= 240
    # instant-ngp's normalisation, recorded: centres at 0.33 p + 0.5, box the aabb_scale=4 cube on 0.5.
    np.testing.assert_allclose(ds.file_to_world, [[0.33, 0, 0, 0.5], [0, 0.33, 0, 0.5], [0, 0, 0.33, 0.5], [0, 0, 0, 1]])
    np.testing.assert_allclose(ds.aabb, [[-1.5] * 3, [2.5] * 3])
    centres = np.stack([c.origin for c in ds.cameras])
    assert (centres > ds.aabb[0]).all() and (centres < ds.aabb[1]).all()
    assert _listing(FOX) == before  # nothing written into the capture
