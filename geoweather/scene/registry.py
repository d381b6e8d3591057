"""The scene sources: one registry, each source chosen by a sniffer of the spec and its content.

`load_scene(spec)` (in `scene.sources`) asks every registered source, in order, whether the
spec is one of its own, and the first that says yes loads it. A spec is the string the user gave
(`"synthetic:street"`, a file, a folder); a sniffer sees it as a `Spec` — the string, and the
path with what it holds (`is_file`, `is_dir`, a PLY's header) when it names one that exists.

Registering a source is one call, from any module (the 3DGS source fills the `splat` slot
this way; a package above geoweather may add its own):

    from geoweather.scene.registry import register_source

    register_source("splat", sniff=lambda spec: spec.ply_has("vertex", "f_dc_0", "opacity"),
                    load=load_splat_scene, describe="a 3D Gaussian splat .ply")

`sniff(spec) -> bool` must be cheap (a suffix, a marker file, a PLY header: never the whole
file) and must not raise for specs that are not its own; `load(spec, *, backend) -> Scene` may
raise ConfigError with one line naming the file. A load gets `up=` and `metres_per_unit=` as
keywords too when the caller gave them (the scene frame, `load_scene`); a source in the file's
own coordinates brings itself into the scene frame (`scene.scene.source_frame`). Registering a name that exists replaces that
source in place (same position in the order), so a placeholder slot is filled without
reordering; `before=NAME` puts a new source ahead of an existing one.

The built-in order (scene.sources): synthetic, splat, point cloud, mesh, capture/dataset, run.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Callable

from ..config import ConfigError


@dataclass(frozen=True)
class Spec:
    """What a sniffer sees: the spec string, and its path when it names one that exists."""

    text: str

    @cached_property
    def path(self) -> Path | None:
        if self.text.startswith("synthetic:"):
            return None
        p = Path(self.text)
        return p if p.exists() else None

    @property
    def is_file(self) -> bool:
        return self.path is not None and self.path.is_file()

    @property
    def is_dir(self) -> bool:
        return self.path is not None and self.path.is_dir()

    @property
    def suffix(self) -> str:
        return Path(self.text).suffix.lower()

    def has(self, name: str) -> bool:
        """Whether the spec is a folder holding `name`."""
        return self.is_dir and (self.path / name).exists()

    @cached_property
    def ply_header(self) -> dict[str, list[str]] | None:
        """element name -> its property names, for a file that starts like a PLY; else None."""
        if not self.is_file:
            return None
        from ..io.ply import read_ply_header

        return read_ply_header(self.path)

    def ply_has(self, element: str, *properties: str) -> bool:
        """Whether the file is a PLY whose `element` has (at least) these properties."""
        h = self.ply_header
        return h is not None and element in h and all(p in h[element] for p in properties)


@dataclass(frozen=True)
class Source:
    name: str
    sniff: Callable[[Spec], bool]
    load: Callable[..., object]  # load(spec: Spec, *, backend: str[, up, metres_per_unit]) -> Scene
    describe: str = ""
    """What the source reads, for the error that lists what a spec may be."""


SOURCES: list[Source] = []
"""The registered sources, in the order their sniffers are asked."""


def register_source(name: str, *, sniff: Callable[[Spec], bool], load: Callable[..., object], describe: str = "",
                    before: str | None = None) -> Source:
    """Register (or replace, in place, by name) a scene source; -> the Source."""
    src = Source(name, sniff, load, describe)
    names = [s.name for s in SOURCES]
    if name in names:
        SOURCES[names.index(name)] = src
    elif before is not None:
        if before not in names:
            raise KeyError(f"register_source: no source named {before!r} to go before")
        SOURCES.insert(names.index(before), src)
    else:
        SOURCES.append(src)
    return src


def find_source(spec: str | Path) -> tuple[Source, Spec]:
    """The first registered source whose sniffer claims `spec` -> (source, spec)."""
    s = Spec(str(spec))
    for src in SOURCES:
        if src.sniff(s):
            return src, s
    known = "; ".join(f"{x.name}: {x.describe}" for x in SOURCES if x.describe)
    raise ConfigError(f"{spec}: no scene source reads this ({known})")
