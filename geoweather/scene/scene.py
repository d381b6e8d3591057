"""`Scene`: geometry (mesh + face labels), appearance, sky and sun, which way is up, and the
similarity transform (`SceneFrame`) that brought its source into the scene frame."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Sequence

import sys

import numpy as np

from ..cameras import Camera, CameraPath, orbit_camera_path, ORBIT_SPEED_DEG_S
from ..contracts import Appearance
from ..conventions import GROUND_LABELS, LABELS, WORLD_UP
from ..geometry.scene_frame import ASSUMED_SCALES, FRAME_SAMPLES, SceneFrame, estimate_scene_frame, surface_samples
from ..rays import RayCaster
from .sky import Sky



@dataclass(eq=False)
class Scene:
    """A scene every weather asks questions of.

    vertices: (V, 3) float32 metres; faces: (F, 3) int64; face_labels: (F,) uint8 class ids
    (`gw.LABELS`); appearance shades hits on the mesh; camera_path: the default path, a
    `CameraPath` in physical time, or a camera list's sampler camera_path(n, width, height)
    (a capture's own cameras, with no time). Everything is in the scene frame (+Z up, metres,
    ground at z = 0); `frame` maps the source's own coordinates into it and records how it was
    obtained.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_labels: np.ndarray
    appearance: Appearance
    sky: Sky = field(default_factory=Sky)
    up: np.ndarray = field(default_factory=lambda: WORLD_UP.copy())
    camera_path: CameraPath | Callable[..., Sequence[Camera]] | None = None
    backend: str = "auto"
    frame: SceneFrame = field(default_factory=SceneFrame)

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
    def ground_reference(self) -> str:
        """What z = 0 is: "floor" (a fitted or built ground), "tabletop" (a table top below the
        cameras, `scene_frame.support_kind`, from the mesh or from the capture's own points), or "lowest_surface" where the scene has no ground
        below its cameras (a flood's level is then relative to that surface)."""
        method = self.frame.ground.method
        return {"lowest_surface": "lowest_surface", "tabletop": "tabletop", "sfm_tabletop": "tabletop"}.get(method, "floor")

    @property
    def seen_table(self) -> np.ndarray | None:
        """(K, 3) the outline at z = 0 of the table top the capture's own triangulated points show
        (`SceneFrame.seen_table`), or None: where a flood's water may stand on the table beyond the
        faces the mesh holds of it."""
        return self.frame.seen_table

    @property
    def seen_table_points(self) -> np.ndarray | None:
        """(N, 3) the points of that table top (`SceneFrame.seen_table_points`), or None."""
        return self.frame.seen_table_points

    @property
    def scale_is_assumed(self) -> bool:
        """Whether the metres of the scene frame rest on an assumption about the capture (a camera
        height, a distance to the subject, an extent: `SceneFrame.scale_est`), not on a given or
        measured scale: physical defaults in metres (a fog's 120 m visibility) then mean nothing."""
        return self.frame.scale_est.method in ASSUMED_SCALES

    @cached_property
    def view_distance_m(self) -> float | None:
        """Median distance (metres) from the scene's own cameras (its default path, up to 16 of
        them) to the surface along their optical axes; None where no axis meets the mesh."""
        if self.n_faces == 0:
            return None
        cams = self.overview_cameras(16, width=16, height=16)
        o = np.array([c.origin for c in cams], np.float32)
        d = np.array([c.forward for c in cams], np.float32)
        t = np.asarray(self.caster.intersect(o, d).t, np.float64)
        t = t[np.isfinite(t)]
        return float(np.median(t)) if len(t) else None

    def __getstate__(self) -> dict:
        """Pickled with `view_distance_m` measured where the scene's cameras are: a frame job
        leaves the camera path out (`distribute.job`), and a worker that measured it from the
        orbit of the bounds would size the default fog differently from the driver."""
        if self.camera_path is not None and self.scale_is_assumed:
            self.view_distance_m  # noqa: B018 (cached into __dict__)
        return self.__dict__.copy()

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def labels_present(self) -> set[str]:
        names = {v: k for k, v in LABELS.items()}
        return {names[int(i)] for i in np.unique(self.face_labels) if int(i) in names}

    def default_cameras(self, n: int = 30, *, width: int = 640, height: int = 360, fps: float = 24.0,
                        t0: float = 0.0) -> list[Camera]:
        """n cameras of the scene's default path at t = t0 + i / fps (a capture's camera list,
        which has no time: n of its cameras, spread over it)."""
        path = self.path()
        if isinstance(path, CameraPath):
            return path.sample(n, fps=fps, t0=t0, width=width, height=height)
        return list(path(n, width, height))

    def overview_cameras(self, n: int, *, width: int = 640, height: int = 360) -> list[Camera]:
        """n cameras spread over the whole default path (a drive end to end, one full orbit, a
        capture's list): views for datasets, tests and overviews, not frames of a video."""
        path = self.path()
        if isinstance(path, CameraPath):
            return path.spread(n, width=width, height=height)
        return list(path(n, width, height))

    def path(self) -> CameraPath | Callable[..., Sequence[Camera]]:
        """The default camera path: the scene's own, else an orbit of its bounds."""
        return self.camera_path if self.camera_path is not None else orbit_camera_path_of(self.bounds, up=self.up)


"""A scene's default orbit turns at 10 degrees a second (a full turn in 36 s)."""


def orbit_camera_path_of(bounds: np.ndarray, *, up=WORLD_UP, angular_speed_deg_s: float = ORBIT_SPEED_DEG_S) -> CameraPath:
    """A circle around the bounds' centre, looking at it from ~25 degrees up, in time.

    The radius frames the central part of the bounds (a third of the horizontal diagonal), so
    a large, flat scene such as the street is seen from inside its extent, not as a speck."""
    lo, hi = np.asarray(bounds, np.float64)
    centre = 0.5 * (lo + hi)
    centre[2] = lo[2] + 0.2 * (hi[2] - lo[2])
    radius = max(float(np.linalg.norm((hi - lo)[:2])) / 3.0, 1.0)
    return orbit_camera_path(centre, radius_m=radius, height_m=0.45 * radius, angular_speed_deg_s=angular_speed_deg_s,
                             up=up)


def orbit_cameras(bounds: np.ndarray, n: int, *, width: int, height: int, up=WORLD_UP,
                  fps: float | None = None, t0: float = 0.0) -> list[Camera]:
    """n cameras of `orbit_camera_path_of(bounds)`: at t = t0 + i / fps, or (fps None) spread
    over one full turn."""
    path = orbit_camera_path_of(bounds, up=up)
    if fps is None:
        return path.spread(n, width=width, height=height)
    return path.sample(n, fps=fps, t0=t0, width=width, height=height)


def source_frame(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray | None = None, *,
                 cameras_c2w: np.ndarray | None = None, up="auto", metres_per_unit: float | None = None,
                 depth_scale=None, where: str = "scene", backend: str = "auto", seed: int = 0,
                 caster: RayCaster | None = None, report: bool = True, unitless: bool = False,
                 up_convention=None, seen_support=None) -> SceneFrame:
    """The SceneFrame of a mesh source in its own coordinates (`geometry.scene_frame`).

    vertices (V, 3), faces (F, 3); face_labels (F,) uint8 where the file has labels (their
    ground classes pick the floor), else None; cameras_c2w (M, 4, 4) OpenCV; caster: ray queries
    over this mesh in these coordinates (built here when there are cameras and none is given).
    Prints one line per estimated part to stderr (report=True), so an assumption is never silent.
    unitless: the source's unit means nothing; up_convention: the up its format conventionally
    has, for want of cameras; seen_support: the support plane of the capture's own triangulated
    points (`scene_frame.SeenPlane`), or None (all `estimate_scene_frame`).
    """
    rng = np.random.default_rng([int(seed), 0x5CE4E])
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    pts, normals, fid = surface_samples(v, f, FRAME_SAMPLES, rng)
    ground = None
    if len(pts) and face_labels is not None:
        ground = np.isin(np.asarray(face_labels)[fid], [LABELS[k] for k in GROUND_LABELS])
    if cameras_c2w is not None and len(cameras_c2w) and caster is None and len(f):
        caster = RayCaster(np.asarray(v, np.float32), f, backend=backend)
    frame = estimate_scene_frame(pts, normals, cameras_c2w=cameras_c2w, ground_mask=ground, caster=caster, up=up,
                                 metres_per_unit=metres_per_unit, depth_scale=depth_scale, where=where,
                                 unitless=unitless, up_convention=up_convention, seen_support=seen_support, seed=seed)
    if report:
        for line in frame.summary():
            print(f"{where}: {line}", file=sys.stderr)
    return frame


def camera_to_scene(cam: Camera, frame: SceneFrame) -> Camera:
    """A source camera in the scene frame (same intrinsics; a velocity in source units per second
    becomes metres per second in the scene frame, as the pose does)."""
    from dataclasses import replace

    if frame.is_identity:
        return cam
    v = cam.velocity_m_s
    if v is not None:
        v = tuple(float(x) for x in frame.scale * (np.asarray(frame.rotation, np.float64) @ np.asarray(v, np.float64)))
    return replace(cam, c2w=frame.c2w_to_scene(cam.c2w), velocity_m_s=v)


# Pixels per view the metric-scale estimate compares.
DEPTH_PIXELS = 500
# ... where the depth changes by less than this fraction per pixel: a depth map sampled a fraction
# of a pixel off the pixel centre (a supersampled render keeps one sub-sample) is then still
# within a fraction of a percent of the centre's depth, while grazing surfaces would bias it.
DEPTH_SMOOTH_PER_PX = 0.01


def depth_scale_of(caster: RayCaster, views, *, seed: int = 0):
    """Metres per unit from metric depth: views [(camera in the source frame, z-depth in metres
    (H, W))]; the same pixels' z-depth in the source's units comes from `caster` (the source's
    mesh) -> `scene_frame.scale_from_depth`'s (scale, Estimate), or None without enough pixels."""
    from ..geometry.scene_frame import scale_from_depth

    rng = np.random.default_rng([int(seed), 0xDE9])
    metric, units = [], []
    for cam, depth in views:
        valid = np.isfinite(depth) & (depth > 0)
        filled = np.where(valid, depth, 0.0)
        gy, gx = np.gradient(filled) if min(depth.shape) > 1 else (np.zeros_like(filled), np.zeros_like(filled))
        smooth = valid & (np.maximum(np.abs(gx), np.abs(gy)) <= DEPTH_SMOOTH_PER_PX * np.where(valid, depth, 1.0))
        ok = np.flatnonzero((smooth if smooth.sum() >= 20 else valid).ravel())
        if len(ok) == 0:
            continue
        pix = rng.choice(ok, size=min(DEPTH_PIXELS, len(ok)), replace=False)
        py, px = np.divmod(pix, cam.width)
        d = cam.pixel_dirs(px + 0.5, py + 0.5).reshape(-1, 3).astype(np.float32)
        hits = caster.intersect(np.asarray(cam.origin, np.float32), d)
        units.append(hits.t * (d @ cam.forward.astype(np.float32)))
        metric.append(depth.ravel()[pix])
    if not metric:
        return None
    return scale_from_depth(np.concatenate(metric), np.concatenate(units))
