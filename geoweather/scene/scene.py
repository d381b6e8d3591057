"""`Scene`: geometry (mesh + face labels), appearance, sky and sun, and which way is up."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Sequence

import numpy as np

from ..cameras import Camera
from ..contracts import Appearance
from ..conventions import LABELS, WORLD_UP
from ..rays import RayCaster
from .sky import Sky


@dataclass(eq=False)
class Scene:
    """A scene every weather asks questions of.

    vertices: (V, 3) float32 metres; faces: (F, 3) int64; face_labels: (F,) uint8 class ids
    (`gw.LABELS`); appearance shades hits on the mesh; camera_path(n, width, height) gives a
    default camera path.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_labels: np.ndarray
    appearance: Appearance
    sky: Sky = field(default_factory=Sky)
    up: np.ndarray = field(default_factory=lambda: WORLD_UP.copy())
    camera_path: Callable[..., Sequence[Camera]] | None = None
    backend: str = "auto"

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)
        self.face_labels = np.asarray(self.face_labels, dtype=np.uint8).reshape(-1)
        if len(self.face_labels) != len(self.faces):
            raise ValueError(
                f"scene {self.name}: {len(self.face_labels)} face labels for {len(self.faces)} faces"
            )
        up = np.asarray(self.up, dtype=np.float32)
        self.up = up / np.linalg.norm(up)

    @cached_property
    def caster(self) -> RayCaster:
        """Embree over the scene mesh, built once on first use."""
        return RayCaster(self.vertices, self.faces, backend=self.backend)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float32 axis-aligned min and max corners (zeros for an empty scene)."""
        if len(self.vertices) == 0:
            return np.zeros((2, 3), np.float32)
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def labels_present(self) -> set[str]:
        names = {v: k for k, v in LABELS.items()}
        return {names[int(i)] for i in np.unique(self.face_labels) if int(i) in names}

    def default_cameras(self, n: int = 30, *, width: int = 640, height: int = 360) -> list[Camera]:
        """The scene's default camera path, n cameras at the given resolution."""
        if self.camera_path is not None:
            return list(self.camera_path(n, width, height))
        return orbit_cameras(self.bounds, n, width=width, height=height, up=self.up)


def orbit_cameras(bounds: np.ndarray, n: int, *, width: int, height: int, up=WORLD_UP) -> list[Camera]:
    """n cameras on a circle around the bounds' centre, looking at it from ~25 degrees up.

    The radius frames the central part of the bounds (a third of the horizontal diagonal), so
    a large, flat scene such as the street is seen from inside its extent, not as a speck."""
    lo, hi = np.asarray(bounds, np.float64)
    centre = 0.5 * (lo + hi)
    centre[2] = lo[2] + 0.2 * (hi[2] - lo[2])
    radius = max(float(np.linalg.norm((hi - lo)[:2])) / 3.0, 1.0)
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / max(n, 1)
        eye = centre + radius * np.array([np.cos(a), np.sin(a), 0.45])
        cams.append(Camera.look_at(eye, centre, width=width, height=height, up=up))
    return cams
