"""Fog and smog: Beer–Lambert along every path segment (WeatherCity Eq. 1, ClimateNeRF's smog).

Units. geoweather works in metres: `density_per_m` is the extinction coefficient sigma [1/m].
WeatherCity's default density 0.2 is per unit of its normalised scenes; with s metres per scene
unit it is sigma = 0.2 / s per metre (a street normalised at s ~ 10 m/unit gives 0.02 /m, a
meteorological visibility of 3.912 / 0.02 ~ 196 m). Visibility V (meteorological optical range,
2 % contrast) is the more intuitive control: sigma = 3.912 / V.

Extent. Fog is a layer, not all space: homogeneous fog fills z < `top_m` (default 200 m above
the base height, a deep radiation-fog layer) and every fog is clear beyond `clear_beyond_m` along
each ray (default 5 km). The sky is seen through that extent, so it keeps its colour as the
density goes to 0 (at visibility 1e6 m a horizontal ray keeps 98 % of the sky) instead of
turning to the fog colour at any density, as an infinite medium does.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import ClassVar, Sequence

import numpy as np

from ...config import ConfigError, check_color, check_finite, check_positive, set_frozen
from ...physics.media import (
    KOSCHMIEDER,
    fog_blend,
    layer_blend,
    layer_breaks,
    optical_depth_exponential,
    optical_depth_layer,
    sigma_from_visibility,
)
from ...cameras import Camera
from ...contracts import SceneView
from ..base import NO_SURFACE_TO_SIZE, Medium, WeatherConfig, WeatherLayer, assumed_view_distance, register

SMOG_COLOR = (0.58, 0.52, 0.42)
"""ClimateNeRF's smog: a brownish-grey haze, denser than fog (its supp. §1.4 colours the medium)."""
SMOG_VISIBILITY_M = 60.0
DEFAULT_VISIBILITY_M = 120.0
"""Visibility of a fog given neither visibility_m nor density_per_m, on a scene whose metres are
known (a given or measured scale, the built-in scenes)."""
VISIBILITY_VIEW_DISTANCES = 6.0
"""... and on a scene whose metres rest on an assumption (a capture in arbitrary units:
`Scene.scale_is_assumed`), this many times the distance its cameras see it from
(`Scene.view_distance_m`): the subject keeps exp(-3.912 / 6) = 52 % of its contrast, as the
street does at 120 m seen from ~20 m. A 120 m fog over a 1 m fox head is clear air."""
DEFAULT_LAYER_DEPTH_M = 200.0
"""Default depth of a homogeneous fog layer above its base height (radiation fog: ~100-300 m)."""


@register
@dataclass(frozen=True)
class Fog(WeatherConfig):
    """Homogeneous or height-falling-off fog. Give `visibility_m` or `density_per_m`, not both."""

    name: ClassVar[str] = "fog"

    visibility_m: float | None = None
    """Meteorological optical range in metres (sigma = 3.912 / V). None, and no density: the
    scene chooses, in `prepare` (`default_visibility`): 120 m (`DEFAULT_VISIBILITY_M`), or on a
    scene whose scale is assumed, `VISIBILITY_VIEW_DISTANCES` times the distance its cameras see
    it from, said on stderr and in the layer's `describe`. The config keeps None, so a saved
    config (and the run's fingerprint) records the choice as the scene's, not as 120 m."""
    density_per_m: float | None = None
    """Extinction coefficient sigma in 1/m at `base_height_m` (0 disables the fog)."""
    color: tuple[float, float, float] = (0.8, 0.8, 0.85)
    """Linear RGB of the in-scattered light (WeatherCity's default)."""
    height_falloff_m: float | None = None
    """Scale height H: sigma(z) = sigma0 exp(-(z - base) / H). None: homogeneous."""
    base_height_m: float = 0.0
    """Height (world z, metres) at which the density equals `density_per_m`."""
    top_m: float | None = None
    """Homogeneous fog: world z of the layer's top, clear air above. None: base_height_m + 200 m."""
    clear_beyond_m: float = 5000.0
    """Distance along a ray past which the air is clear (inf: unbounded, the sky is fog-coloured
    at any density)."""

    def __post_init__(self) -> None:
        if self.visibility_m is not None and self.density_per_m is not None:
            raise ConfigError("fog: give visibility_m or density_per_m, not both")
        if self.visibility_m is not None:
            check_positive("fog.visibility_m", self.visibility_m)
        if self.density_per_m is not None:
            check_positive("fog.density_per_m", self.density_per_m, allow_zero=True)
        set_frozen(self, "color", check_color("fog.color", self.color))
        if self.height_falloff_m is not None:
            check_positive("fog.height_falloff_m", self.height_falloff_m)
        check_finite("fog.base_height_m", self.base_height_m)
        if self.top_m is None:
            set_frozen(self, "top_m", float(self.base_height_m) + DEFAULT_LAYER_DEPTH_M)
        check_finite("fog.top_m", self.top_m)
        if float(self.top_m) <= float(self.base_height_m) and self.height_falloff_m is None:
            raise ConfigError(f"fog.top_m: must be above base_height_m ({self.base_height_m}), got {self.top_m}")
        far = self.clear_beyond_m
        if isinstance(far, bool) or not isinstance(far, (int, float)) or not far > 0:  # nan fails > 0
            raise ConfigError(f"fog.clear_beyond_m: expected a number > 0 (inf: unbounded), got {far!r}")

    metric_visibility_m: ClassVar[float] = DEFAULT_VISIBILITY_M
    """The visibility of a config that gives none, on a scene of known scale."""

    @property
    def sigma(self) -> float:
        """Extinction coefficient [1/m] at the base height (with neither given: at the metric
        default, `metric_visibility_m`; `prepare` may choose another for the scene)."""
        if self.density_per_m is not None:
            return float(self.density_per_m)
        return sigma_from_visibility(float(self.metric_visibility_m if self.visibility_m is None else self.visibility_m))

    @classmethod
    def smog(cls, visibility_m: float = SMOG_VISIBILITY_M, **kw) -> "Fog":
        """ClimateNeRF's smog: a coloured, denser medium."""
        return cls(visibility_m=visibility_m, color=kw.pop("color", SMOG_COLOR), **kw)

    def default_visibility(self, scene: SceneView) -> tuple[float, str]:
        """(visibility in metres, how it was chosen) for a config that gives neither visibility
        nor density: `metric_visibility_m` on a scene of known scale (or one whose cameras see no
        surface), else `VISIBILITY_VIEW_DISTANCES` x its view distance (in Smog's ratio to Fog)."""
        metric = float(self.metric_visibility_m)
        assumed, dist = assumed_view_distance(scene)
        if not assumed:
            return metric, f"{metric:g} m, the default on a scene of known scale"
        if dist is None:
            return metric, f"{metric:g} m, the default: {NO_SURFACE_TO_SIZE} (give visibility_m to choose)"
        k = VISIBILITY_VIEW_DISTANCES * metric / DEFAULT_VISIBILITY_M
        return k * float(dist), (f"{k * float(dist):.3g} m, {k:g} x the {dist:.3g} m its cameras see it from (the scene's "
                                 f"metres are assumed, so the {metric:g} m default means nothing there; give visibility_m to choose)")

    def prepare(self, scene: SceneView, cameras: Sequence[Camera], *, seed: int = 0) -> "FogLayer":
        if self.visibility_m is not None or self.density_per_m is not None:
            return FogLayer(self)
        v, note = self.default_visibility(scene)
        if assumed_view_distance(scene)[0]:
            print(f"geoweather: {self.name}: visibility {note}", file=sys.stderr, flush=True)
        return FogLayer(self, visibility_m=v, visibility_from=note)


@register
@dataclass(frozen=True)
class Smog(Fog):
    """Fog with ClimateNeRF's smog defaults: brownish, 60 m visibility (on a scene of known scale)."""

    name: ClassVar[str] = "smog"
    metric_visibility_m: ClassVar[float] = SMOG_VISIBILITY_M
    color: tuple[float, float, float] = SMOG_COLOR


class FogMedium(Medium):
    def __init__(self, config: Fog, *, visibility_m: float | None = None):
        """`visibility_m`: the one the scene chose for a config that gives none (`Fog.prepare`)."""
        self.config = config
        self.sigma = config.sigma if visibility_m is None else sigma_from_visibility(float(visibility_m))
        self.color = np.asarray(config.color, np.float32)

    def optical_depth(self, origins, dirs, dist):
        c = self.config
        origins = np.broadcast_to(origins, np.shape(dirs))
        if c.height_falloff_m is None:
            return optical_depth_layer(self.sigma, float(c.top_m), origins[:, 2], dirs[:, 2], dist, float(c.clear_beyond_m))
        # Clear beyond clear_beyond_m: the exponential fog's segment ends there.
        seg = np.minimum(np.asarray(dist, np.float64), float(c.clear_beyond_m))
        return optical_depth_exponential(
            self.sigma, c.height_falloff_m, c.base_height_m, origins[:, 2], dirs[:, 2], seg
        )

    def layer(self):
        """(sigma, top_m, far_m, color) where the fog is a homogeneous layer, else None."""
        c = self.config
        return None if c.height_falloff_m is not None else (self.sigma, float(c.top_m), float(c.clear_beyond_m), self.color)

    def breaks(self, origins, dirs):
        c = self.config
        oz = np.broadcast_to(np.asarray(origins, np.float64).reshape(-1, 3), np.shape(dirs))[:, 2]
        if c.height_falloff_m is None:
            return layer_breaks(float(c.top_m), oz, np.asarray(dirs)[:, 2], float(c.clear_beyond_m))
        return np.full((len(oz), 1), float(c.clear_beyond_m))

    def attenuate(self, radiance, origins, dirs, dist):
        if self.sigma == 0.0:
            return radiance
        c = self.config
        if c.height_falloff_m is None:  # a homogeneous layer: the fused kernel
            o = np.asarray(origins).reshape(-1, 3)
            oz = o[:1, 2] if o.strides[0] == 0 else o[:, 2]  # one broadcast origin is passed as one
            return layer_blend(radiance, self.sigma, float(c.top_m), oz, np.asarray(dirs).reshape(-1, 3)[:, 2], dist,
                               self.color, float(c.clear_beyond_m))
        return fog_blend(radiance, self.optical_depth(origins, dirs, dist), self.color)


class FogLayer(WeatherLayer):
    def __init__(self, config: Fog, *, visibility_m: float | None = None, visibility_from: str | None = None):
        self.config = config
        self.name = config.name
        self.medium = FogMedium(config, visibility_m=visibility_m)
        self.visibility_from = visibility_from
        """How the visibility was chosen, where the scene chose it (`Fog.prepare`)."""

    def describe(self):
        d = {"sigma_per_m": self.medium.sigma, "visibility_m": KOSCHMIEDER / self.medium.sigma if self.medium.sigma else None}
        if self.visibility_from is not None:
            d["visibility_from"] = self.visibility_from
        return d
