import numpy as np
import pytest

from geoweather.api import camera_velocities
from geoweather.cameras import Camera


def test_camera_velocity_is_the_path_derivative():
    cams = [Camera.look_at([2.0 * i, 0, 1.5], [2.0 * i + 10, 0, 1.5], width=8, height=6) for i in range(4)]
    v = camera_velocities(cams, fps=12.0)
    np.testing.assert_allclose(v, [[24.0, 0, 0]] * 4)  # 2 m per frame at 12 frames/s
    assert camera_velocities(cams[:1], fps=12.0) == [(0.0, 0.0, 0.0)]


def test_steady_fps_reads_the_middle_of_the_run():
    from geoweather.api import steady_fps

    # a slow start (4 s for the first frame), then 10 frames/s
    times = [4.0 + 0.1 * i for i in range(100)]
    assert abs(steady_fps(times) - 10.0) < 1e-9
    assert steady_fps(times[:9]) is None


def test_a_run_records_its_memory_and_engine(tmp_path):
    import json

    import geoweather as gw

    gw.simulate("synthetic:plane", [gw.Fog(visibility_m=30)], resolution=(8, 6), n_frames=12, out=tmp_path / "r",
                progress=False, video=False, keep_frames=False)
    rendered = json.loads((tmp_path / "r" / "manifest.json").read_text())["rendered"]
    assert rendered["distribution"] == {"engine": "serial", "frames_rendered": 12}
    mem = rendered["memory"]["driver_rss_mb"]
    assert set(mem) == {"after_1", "after_10", "end", "peak_sampled"} and mem["end"] > 0


def test_an_export_path_outside_the_run_never_replaces_a_file_without_overwrite(tmp_path):
    # `--snow-export-mesh photos/m.ply` replaced the user's m.ply (the run folder was protected, the export not)
    import pytest

    import geoweather as gw
    from geoweather.config import ConfigError

    mine = tmp_path / "m.ply"
    mine.write_bytes(b"the user's own mesh")
    snow = gw.Snow(depth_m=0.05, export_mesh=str(mine))
    with pytest.raises(ConfigError, match=r"snow.export_mesh: .*m.ply exists \(use --overwrite"):
        gw.simulate("synthetic:box_under_roof", [snow], resolution=(16, 9), n_frames=1, progress=False)
    assert mine.read_bytes() == b"the user's own mesh"
    with pytest.raises(ConfigError, match="export_splat: .*exists"):
        gw.simulate("synthetic:plane", resolution=(16, 9), n_frames=1, progress=False, export_splat=str(mine))


@pytest.mark.parametrize("scale", [np.diag([2.0, 2.0, 2.0]), np.diag([-1.0, 1.0, 1.0]), np.array([[1, 0.3, 0], [0, 1, 0], [0, 0, 1.0]])])
def test_a_python_camera_that_is_not_rigid_is_refused_naming_it(scale):
    import geoweather as gw
    from geoweather.config import ConfigError

    good = gw.Camera.look_at((0.0, -10.0, 2.0), (0.0, 0.0, 0.0), width=16, height=9)
    c2w = good.c2w.copy()
    c2w[:3, :3] = c2w[:3, :3] @ scale  # scaled by 2, mirrored, sheared: rendered as if fine before
    bad = gw.Camera(c2w=c2w, fx=good.fx, fy=good.fy, cx=good.cx, cy=good.cy, width=16, height=9)
    with pytest.raises(ConfigError, match=r"cameras\[1\]: the rotation is not rigid"):
        gw.simulate("synthetic:plane", cameras=[good, bad], resolution=(16, 9), progress=False)


def test_given_cameras_keep_their_own_size_unless_a_resolution_is_asked():
    """A list of portrait 12 x 20 views renders at 12 x 20 (it was stretched to the 640 x 360
    default, changing the aspect); resolution= still sets every frame's size; the scene's own
    path keeps the 640 x 360 default."""
    import geoweather as gw
    from geoweather.api import DEFAULT_RESOLUTION

    cam = gw.Camera.look_at((0.0, -10.0, 2.0), (0.0, 0.0, 0.0), width=12, height=20)
    own = gw.simulate("synthetic:plane", cameras=[cam], progress=False)
    assert own[0].rgb.shape[:2] == (20, 12)
    asked = gw.simulate("synthetic:plane", cameras=[cam], resolution=(10, 6), progress=False)
    assert asked[0].rgb.shape[:2] == (6, 10)
    assert DEFAULT_RESOLUTION == (640, 360)


def test_a_nerf_layout_camera_file_with_only_camera_angle_x_is_a_camera_path_at_the_run_size(tmp_path):
    """transforms_test.json as NeRF-synthetic writes it (camera_angle_x, no w / h): the run's
    resolution gives the size, the angle the focal length at that width."""
    import json

    import numpy as np

    import geoweather as gw
    from geoweather.api import camera_path
    from geoweather.conventions import OPENCV_TO_OPENGL
    from geoweather.run_config import RunConfig

    cam = gw.Camera.look_at((0.0, -10.0, 2.0), (0.0, 0.0, 0.0), width=16, height=9)
    doc = {"camera_angle_x": 0.7, "frames": [{"file_path": "./test/r_0",
                                               "transform_matrix": (cam.c2w @ OPENCV_TO_OPENGL).tolist()}]}
    (tmp_path / "transforms_test.json").write_text(json.dumps(doc))
    run = RunConfig(scene="synthetic:plane", cameras=str(tmp_path / "transforms_test.json"), resolution=(32, 18), frames=1)
    (got,) = camera_path(gw.load_scene("synthetic:plane"), run)
    assert (got.width, got.height) == (32, 18) and abs(got.fx - 16 / np.tan(0.35)) < 1e-9


def test_a_camera_file_with_fl_x_in_pixels_but_no_size_is_still_refused_at_the_run_size(tmp_path):
    """fl_x: 500 of an image size the file does not state: filling w / h with the run's size would
    make a 7 deg field of view silently; only an angle-only file takes the run's size."""
    import json

    import pytest

    import geoweather as gw
    from geoweather.config import ConfigError
    from geoweather.conventions import OPENCV_TO_OPENGL
    from geoweather.io.transforms import read_transforms

    cam = gw.Camera.look_at((0.0, -10.0, 2.0), (0.0, 0.0, 0.0), width=16, height=9)
    doc = {"fl_x": 500.0, "frames": [{"transform_matrix": (cam.c2w @ OPENCV_TO_OPENGL).tolist()}]}
    (tmp_path / "cams.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"frames\[0\]\.w missing"):
        read_transforms(tmp_path / "cams.json", size=(64, 36))
