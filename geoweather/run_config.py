"""`RunConfig`: the one description of a run, for `gw.simulate`, the command line and TOML.

A run config is frozen and checked when built, field by field against its annotations (the one
typed check of `config.typed`) and then for what the values mean: a resolution whose frame
cannot fit in memory, a frame count that cannot be held, a seed numpy cannot take are refused
with the number and the limit, before any scene is loaded.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping

from .config import ConfigError, check_export_path, check_fits, config_from_mapping, format_bytes, typed
from .weather.base import WeatherConfig

FRAME_BYTES_PER_SAMPLE = 400
"""Peak memory of rendering one frame, bytes per (super)sample: measured 103 (no weather), 110
(fog), 244 (rain), 331 (flood, the largest) with tracemalloc at 320x180; rounded up."""
MAX_FRAMES = 100_000
"""Frames of one run (69 min at 24 fps): every camera is held and written to progress.json and
the manifest (~0.5 KB each); a longer film is several runs with t0."""
MIN_FPS, MAX_FPS = 1e-4, 1000.0
"""Frame rates a run can have: frame i is at t0 + i / fps and the video's time base is 1 / fps,
so a rate of 1e-320 (a denormal) makes every frame after the first infinitely late; 1e-4 is a
frame every 2.8 hours of scene time, 1000 a high-speed camera's."""
MAX_SUPERSAMPLE = 8
MAX_SEED = 2**32 - 1
"""numpy's seed sequences take any non-negative integer; 32 bits keep `seed + offset` exact."""
CAMERA_SPECS = ("default", "orbit")
MAX_WORKERS = 4096
"""Worker processes or Ray actors of one run (each holds the scene and its prepared weather)."""
RAY_OUTPUTS = ("auto", "shared", "driver")


@dataclass(frozen=True)
class RunConfig:
    """Where a run comes from, what it renders and where it goes; the weather is separate
    (`simulate(scene, weather, ...)`), or the `weather` field here."""

    name: ClassVar[str] = ""

    scene: str = "synthetic:street"
    """synthetic:street (or plane, box_under_roof, empty), a mesh file, a dataset or a reconstruct run folder."""
    up: str = "auto"
    """The scene file's up direction: auto (estimated), +x/-x/+y/-y/+z/-z, or x,y,z."""
    metres_per_unit: float | None = None
    """The scene file's unit in metres; None: estimated (and the estimate stated)."""
    background: str | None = None
    """A reconstruction run's rays that miss its mesh show: shell (its outer shell, at its depth) or sky; None: the run's default (shell where it has one)."""
    background_samples: int | None = None
    """A reconstruction run: samples a missed ray takes through its outer shell; None: as trained."""
    background_depth_level: float | None = None
    """A reconstruction run: the outer shell's transmittance at which a missed pixel's depth is read, in [0.5, 1) (0.5: its median crossing); None: the default (`field_scene.BACKGROUND_DEPTH_LEVEL`)."""
    shell_mesh: bool = False
    """A reconstruction run meshed with --extract-outer: keep the shell's faces as geometry (rays, snow and the flood see them)."""
    cameras: str = "default"
    """Camera path: default (the scene's own), orbit, or a transforms.json."""
    weather: tuple[WeatherConfig, ...] = ()
    """Weather configs (gw.Fog(...), ...), applied in order."""
    resolution: tuple[int, int] = (640, 360)
    """Frame width and height in pixels (WIDTHxHEIGHT on the command line)."""
    frames: int = 30
    """Number of frames along the camera path."""
    fps: float = 24.0
    """Frames per second of scene time and of the video."""
    t0: float = 0.0
    """Scene time of the first frame, seconds."""
    seed: int = 0
    """Seed of every random choice, 0 .. 2**32 - 1."""
    supersample: int = 1
    """s x s samples per pixel, 1 .. 8."""
    out: str | None = None
    """Run folder; None: frames are only returned."""
    overwrite: bool = False
    """Replace a finished or unfinished run in `out` (only geoweather's own files are deleted)."""
    resume: bool = False
    """Continue an interrupted run in `out` with only its missing frames."""
    video: bool = True
    """Encode video.mp4 from the frames."""
    export_splat: str | None = None
    """Also write the weathered scene as a 3DGS .ply here (a splat scene: its Gaussians in its file's frame, plus the snow cover and the water as Gaussians)."""
    keep_frames: bool = True
    """Return every frame's arrays (the command line does not: memory stays flat)."""
    progress: bool = True
    """Show a progress bar."""
    workers: int | str | None = None
    """Worker processes rendering the frames: N, or auto (one per core; each gets cores / N threads); None: 1 (this process), or auto with ray."""
    ray: str | None = None
    """Render on Ray: local (start one on this machine), auto (the cluster `ray start` or RAY_ADDRESS names) or an address HOST:PORT; None: no Ray."""
    ray_output: str = "auto"
    """With ray, where frames go: shared (workers write into out), driver (sent back, written here), auto (shared where every worker sees out)."""

    def __post_init__(self) -> None:
        w, h = self.resolution
        if w < 1 or h < 1:
            raise ConfigError(f"resolution: width and height must be >= 1, got {w}x{h}")
        if not 1 <= self.supersample <= MAX_SUPERSAMPLE:
            raise ConfigError(f"supersample: must be in 1..{MAX_SUPERSAMPLE}, got {self.supersample}")
        samples = w * h * self.supersample**2
        check_fits("resolution", samples * FRAME_BYTES_PER_SAMPLE,
                   f"a {w}x{h} frame at supersample {self.supersample}",
                   hint=f"{FRAME_BYTES_PER_SAMPLE} B per sample")
        if not 1 <= self.frames <= MAX_FRAMES:
            raise ConfigError(f"frames: must be in 1..{MAX_FRAMES} (one run holds every camera; "
                              f"render a longer film as several runs with t0), got {self.frames}")
        if not MIN_FPS <= self.fps <= MAX_FPS:
            raise ConfigError(f"fps: must be in [{MIN_FPS:g}, {MAX_FPS:g}] frames per second, got {self.fps:g}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"seed: must be an integer in 0..{MAX_SEED}, got {self.seed}")
        if self.overwrite and self.resume:
            raise ConfigError("overwrite, resume: give one of them (overwrite starts over, resume continues)")
        if not self.cameras.strip():
            raise ConfigError("cameras: empty; give default, orbit or a transforms.json")
        if self.metres_per_unit is not None and not self.metres_per_unit > 0:
            raise ConfigError(f"metres_per_unit: must be > 0, got {self.metres_per_unit}")
        if self.background is not None or self.background_samples is not None or self.background_depth_level is not None:
            from .scene.sources import run_options

            run_options(self.background, self.background_samples, background_depth_level=self.background_depth_level)
        if self.out is not None and not self.out.strip():
            raise ConfigError("out: empty path; give a run folder")
        if self.export_splat is not None:
            check_export_path("export_splat", self.export_splat, (".ply",))
        if self.workers is None:
            pass
        elif isinstance(self.workers, str):
            if self.workers.strip().lower() != "auto":
                raise ConfigError(f"workers: expected a number of processes or auto, got {self.workers!r}")
            object.__setattr__(self, "workers", "auto")
        elif not 1 <= self.workers <= MAX_WORKERS:
            raise ConfigError(f"workers: must be in 1..{MAX_WORKERS} or auto, got {self.workers}")
        if self.ray is not None and not self.ray.strip():
            raise ConfigError("ray: empty; give local, auto or a cluster address HOST:PORT")
        if self.ray_output not in RAY_OUTPUTS:
            raise ConfigError(f"ray_output: one of {', '.join(RAY_OUTPUTS)}, got {self.ray_output!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, where: str, strict: bool = True, base: "RunConfig | None" = None) -> "RunConfig":
        """A run config from TOML/JSON keys (strict types) or command-line strings (strict=False),
        on top of `base`'s values; unknown keys are an error naming `where`."""
        base = base if base is not None else cls()
        merged = {**{f.name: getattr(base, f.name) for f in dataclasses.fields(cls)}}
        unknown = sorted(set(data) - set(merged) - {"weather"})
        if unknown:
            known = ", ".join(f.name for f in dataclasses.fields(cls) if f.name != "weather")
            raise ConfigError(f"{where}: unknown key {unknown[0]!r} (known: {known}, or a weather table)")
        merged.update(data)
        return config_from_mapping(cls, merged, where="", strict=strict)

    def replace(self, **changes: Any) -> "RunConfig":
        return dataclasses.replace(self, **changes)

    def output_bytes(self) -> int:
        """Estimated size of the run folder: depth exactly (float32), PNGs at their worst."""
        w, h = self.resolution
        per_frame = w * h * (4 + 3 + 1) + 4096
        return self.frames * per_frame + (self.frames * w * h // 10 if self.video else 0)

    def describe_output(self) -> str:
        return format_bytes(self.output_bytes())


typed(RunConfig)
