"""geoweather: render a reconstructed 3D scene under controllable, physically grounded weather.

    import geoweather as gw
    scene = gw.load_scene("synthetic:street")
    cams = scene.default_cameras(n=30)
    frames = gw.simulate(scene, weather=[gw.Fog(visibility_m=80)], cameras=cams, out="renders/fog")
"""
import os as _os

# geoweather's per-pixel numpy work is memory-bound, and BLAS threads only contend with Embree's
# for the cores (measured: 40x slower small products under load). A user's own setting wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .api import simulate
from .gen import write_synthetic_dataset
from .cameras import Camera
from .config import ConfigError
from .conventions import LABELS
from .render.frame import Frame
from .run_config import RunConfig
from .scene import Scene, Sky, Sun
from .scene.sources import load_scene
from .weather import WEATHERS, Fog, Smog
from .weather import Flood
from .weather import Rain, Snowfall
from .weather import Snow

__version__ = "0.1.0"

__all__ = [
    "LABELS", "WEATHERS", "Camera", "ConfigError", "Flood", "Fog", "Frame", "Rain", "RunConfig", "Scene", "Sky", "Smog", "Snow", "Snowfall", "Sun",
    "load_scene", "simulate", "write_synthetic_dataset",
]
