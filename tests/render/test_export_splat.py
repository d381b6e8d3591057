"""--export-splat: the weathered splat scene written as a 3DGS .ply in its file's frame: the
scene's own Gaussians as loaded, the snow cover and the water as discs."""
from __future__ import annotations

import json

import numpy as np
import pytest

import data_gen
import geoweather as gw
from data_gen.splats import mesh_splats
from geoweather.io.splat import SH_C0, SplatData, read_splat, write_splat
from geoweather.raster.splats import quat_multiply, rotmat_to_quat
from geoweather.run_config import RunConfig
from geoweather.scene.splat_scene import SplatSceneConfig, load_splat_scene

ROT = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # x_file = 3 R x: the file is +y up, in thirds of a metre
UNITS_PER_M = 3.0


@pytest.fixture(scope="module")
def splat_file(tmp_path_factory):
    s = mesh_splats(data_gen.box_under_roof(), 12_000, rng=np.random.default_rng(0))
    d = SplatData(**s.file_fields())
    q = quat_multiply(rotmat_to_quat(ROT)[None], d.unit_quats.astype(np.float64))
    f = SplatData(means=(UNITS_PER_M * d.means @ ROT.T).astype(np.float32), sh=d.sh, opacity_logit=d.opacity_logit,
                  log_scales=(d.log_scales + np.log(UNITS_PER_M)).astype(np.float32), quats=q.astype(np.float32))
    path = tmp_path_factory.mktemp("export") / "point_cloud.ply"
    write_splat(path, f)
    return path, f


@pytest.fixture(scope="module")
def scene(splat_file):
    return load_splat_scene(splat_file[0], config=SplatSceneConfig(up="+y", metres_per_unit=1 / UNITS_PER_M, fusion_width=96,
                                                                   max_resolution=64, frame_views=8))


def test_snow_and_flood_export_the_scene_as_loaded_plus_snow_and_water_discs(scene, splat_file, tmp_path):
    src = splat_file[1]
    out = tmp_path / "weathered.ply"
    cam = scene.default_cameras(1, width=32, height=24)[0]
    gw.simulate(scene, [gw.Snow(depth_m=0.1), gw.Flood(level_m=0.3)], [cam], resolution=(640, 360), out=tmp_path / "run", video=False,
                progress=False, export_splat=out)
    rec = json.loads((tmp_path / "run" / "manifest.json").read_text())["rendered"]["export_splat"]
    n = rec["gaussians"]
    assert n["scene"] == len(src) and n["snow"] > 100 and n["flood"] > 100
    got = read_splat(out)
    assert len(got) == sum(n.values())
    # the scene's Gaussians come back in the file's frame and parameters
    k = len(src)
    np.testing.assert_allclose(got.means[:k], src.means, atol=2e-5 * np.abs(src.means).max())
    np.testing.assert_allclose(got.log_scales[:k], src.log_scales, atol=1e-5)
    np.testing.assert_allclose(got.opacity_logit[:k], src.opacity_logit, atol=1e-3)
    np.testing.assert_array_equal(got.sh[:k], src.sh)
    dq = np.abs(np.einsum("ij,ij->i", got.unit_quats[:k], src.unit_quats))
    assert dq.min() > 1 - 1e-5  # the same rotation (q and -q)
    # snow: white discs above the ground; water: discs at the level, in the file's frame (+y up)
    snow = slice(k, k + n["snow"])
    colour = 0.5 + SH_C0 * got.sh[snow, 0]
    assert np.median(colour) > 0.8
    height = got.means[snow, 1] / UNITS_PER_M  # the cover's top on the ground and the roof (2.7 m); its
    assert 0.0 < np.median(height) < 0.3 and (height > 2.6).mean() > 0.02, np.percentile(height, [50, 90, 99])
    water = slice(k + n["snow"], None)
    np.testing.assert_allclose(got.means[water, 1] / UNITS_PER_M, 0.3, atol=0.02)
    # the discs are flat and lie in their surface: the water's thin axis is the file's +y
    thin = np.argmin(got.log_scales[water], axis=1)
    from geoweather.raster.splats import quats_to_rotmats

    axes = quats_to_rotmats(got.unit_quats[water])[np.arange(len(thin)), :, thin]
    assert np.abs(axes[:, 1]).min() > 0.999


def test_export_splat_of_a_mesh_scene_is_one_clear_line(tmp_path):
    scene = gw.load_scene("synthetic:plane")
    cam = scene.default_cameras(1, width=16, height=12)[0]
    with pytest.raises(gw.ConfigError, match="export_splat: .* is not a 3D Gaussian splat scene"):
        gw.simulate(scene, [], [cam], progress=False, export_splat=tmp_path / "x.ply")


@pytest.mark.parametrize("path, message", [("scene.txt", "must end in .ply"), ("no/such/dir/x.ply", "does not exist")])
def test_export_splat_path_is_checked_when_given(tmp_path, path, message):
    with pytest.raises(gw.ConfigError, match=f"export_splat: .*{message}|export_splat: {message}"):
        RunConfig(export_splat=str(tmp_path / path) if "/" in path else path)


def test_cli_export_splat_flag(splat_file, tmp_path):
    from geoweather.cli import main

    out = tmp_path / "w.ply"
    rc = main(["simulate", "--scene", str(splat_file[0]), "--up", "+y", "--metres-per-unit", str(1 / UNITS_PER_M),
               "--flood", "--frames", "1", "--resolution", "32x24", "--no-video", "--quiet", "--out", str(tmp_path / "run"),
               "--export-splat", str(out)])
    assert rc == 0 and len(read_splat(out)) > len(splat_file[1])
