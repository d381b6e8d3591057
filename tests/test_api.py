import numpy as np

from geoweather.api import camera_velocities
from geoweather.cameras import Camera


def test_camera_velocity_is_the_path_derivative():
    cams = [Camera.look_at([2.0 * i, 0, 1.5], [2.0 * i + 10, 0, 1.5], width=8, height=6) for i in range(4)]
    v = camera_velocities(cams, fps=12.0)
    np.testing.assert_allclose(v, [[24.0, 0, 0]] * 4)  # 2 m per frame at 12 frames/s
    assert camera_velocities(cams[:1], fps=12.0) == [(0.0, 0.0, 0.0)]
