"""The default fog visibility on a scene whose metres are assumed (a capture in arbitrary units):
a multiple of the distance its cameras see it from, said in the layer's description, instead of
a fixed 120 m; a scene with a known scale, and a visibility given, keep theirs."""
from dataclasses import replace

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.geometry.scene_frame import Estimate, SceneFrame
from geoweather.scene.appearance import MeshAppearance
from geoweather.scene.scene import Scene
from geoweather.weather.media.fog import DEFAULT_VISIBILITY_M, SMOG_VISIBILITY_M, VISIBILITY_VIEW_DISTANCES, Fog, Smog


def wall_scene(scale_method: str, distance: float = 2.0) -> Scene:
    """A 4 x 4 wall at y = distance, seen by two cameras at the origin's height looking at it."""
    v = np.array([[-2, distance, -2], [2, distance, -2], [2, distance, 2], [-2, distance, 2]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    cams = [Camera.look_at((x, 0.0, 0.0), (x, distance, 0.0), width=32, height=24) for x in (-0.5, 0.5)]
    frame = SceneFrame(scale_est=Estimate(scale_method, 0.25))
    return Scene("wall", v, f, np.zeros(2, np.uint8), MeshAppearance(np.full((2, 3), 0.5, np.float32)),
                 camera_path=lambda n, w, h: [c.resized(w, h) for c in cams[:n]], frame=frame)


def test_assumed_scale_sizes_the_default_visibility_to_the_view_distance():
    scene = wall_scene("object_distance", distance=2.0)
    assert scene.scale_is_assumed and scene.view_distance_m == pytest.approx(2.0, rel=1e-5)
    layer = Fog().prepare(scene, [])
    assert layer.describe()["visibility_m"] == pytest.approx(VISIBILITY_VIEW_DISTANCES * 2.0, rel=1e-5)
    assert "assumed" in layer.describe()["visibility_from"]


def test_smog_keeps_its_ratio_to_fog_on_an_assumed_scale():
    scene = wall_scene("camera_height", distance=3.0)
    v = Smog().prepare(scene, []).describe()["visibility_m"]
    assert v == pytest.approx(VISIBILITY_VIEW_DISTANCES * 3.0 * SMOG_VISIBILITY_M / DEFAULT_VISIBILITY_M, rel=1e-5)


@pytest.mark.parametrize("method", ["given", "metric_depth", "scene frame"])
def test_known_scale_keeps_the_metric_default(method):
    layer = Fog().prepare(wall_scene(method), [])
    assert layer.describe()["visibility_m"] == pytest.approx(DEFAULT_VISIBILITY_M)
    assert "known scale" in layer.describe()["visibility_from"]


def test_given_visibility_or_density_is_kept_on_an_assumed_scale():
    scene = wall_scene("object_distance")
    assert Fog(visibility_m=50.0).prepare(scene, []).describe()["visibility_m"] == pytest.approx(50.0)
    assert Fog(density_per_m=0.1).prepare(scene, []).describe()["sigma_per_m"] == pytest.approx(0.1)
    # A copy keeps the default as the scene's choice (the config holds None, not 120 m).
    assert replace(Fog(), color=(1.0, 1.0, 1.0)).prepare(scene, []).describe()["visibility_m"] == pytest.approx(
        VISIBILITY_VIEW_DISTANCES * 2.0, rel=1e-5)


def test_no_surface_in_view_keeps_the_metric_default():
    """Cameras whose axes miss the mesh (looking away) give no view distance: 120 m, as before."""
    scene = wall_scene("object_distance")
    away = [Camera.look_at((0.0, 0.0, 0.0), (0.0, -1.0, 0.0), width=8, height=8)]
    scene.camera_path = lambda n, w, h: away
    assert scene.view_distance_m is None
    assert Fog().prepare(scene, []).describe()["visibility_m"] == pytest.approx(DEFAULT_VISIBILITY_M)


def test_the_scene_relative_default_is_in_the_config_not_a_hidden_attribute():
    """Fog() holds visibility_m None (the scene chooses at prepare), so it differs from an explicit
    120 m in equality, in the saved config and in the run's fingerprint; the saved config read
    back chooses the same visibility on the same scene; the medium renders what describe says."""
    from geoweather.api import weather_to_dict
    from geoweather.io.outputs import fingerprint
    from geoweather.physics.media import KOSCHMIEDER

    assert Fog() != Fog(visibility_m=120.0) and Fog().visibility_m is None and Smog().visibility_m is None
    saved = weather_to_dict(Fog())
    assert saved["visibility_m"] is None
    assert fingerprint(saved) != fingerprint(weather_to_dict(Fog(visibility_m=120.0)))
    scene = wall_scene("object_distance", distance=2.0)
    again = Fog(**{k: v for k, v in saved.items() if k != "type"})
    layer = again.prepare(scene, [])
    assert layer.describe()["visibility_m"] == pytest.approx(Fog().prepare(scene, []).describe()["visibility_m"])
    assert layer.medium.sigma == pytest.approx(KOSCHMIEDER / (VISIBILITY_VIEW_DISTANCES * 2.0), rel=1e-5)
    assert not hasattr(Fog(), "_default_visibility")


def test_a_worker_sizes_the_default_fog_as_the_driver_does():
    """The frame job drops the scene's camera path; the view distance measured from it travels
    with the scene, so a worker preparing its own fog gets the driver's visibility (not one from
    the orbit of the bounds: 8.77 m against 12 m on this wall before)."""
    from geoweather.distribute.job import FrameJob, dumps_job, loads_job

    scene = wall_scene("object_distance", distance=2.0)
    job = loads_job(dumps_job(FrameJob(scene=scene, weather=(Fog(),), cameras=[], times=[], velocities=[])))
    assert job.scene.camera_path is None
    v = [Fog().prepare(s, []).describe()["visibility_m"] for s in (scene, job.scene)]
    assert v[1] == pytest.approx(v[0]) and v[0] == pytest.approx(VISIBILITY_VIEW_DISTANCES * 2.0, rel=1e-5)
