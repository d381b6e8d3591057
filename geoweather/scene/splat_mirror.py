"""A splat's own colour for rays reflected by a water plane: its render from the mirrored camera.

For calm planar water the reflected view is exactly a render from the camera mirrored in the
water plane (the reflected ray of pixel p IS the mirrored camera's ray through p), with only the
Gaussians above the water (those below are under it, not in the reflection). `mirrored_image`
renders that view once per (camera, plane); `mirror_lookup` colours rays with it:

* a ray leaving upward that is (within `ALIGN_PX` of a pixel) one of the mirrored camera's rays
  takes that pixel: the splat composited over the sky along the ray, as the primary view does;
  calm water's reflection rays all are (the exact case);
* any other upward ray (waves, the glossy lobe's side directions) whose hit on the fused mesh
  the mirrored camera sees at the same depth (within `tol_m`, the proxy's offset from the
  splat's surface) takes the splat's colour of that pixel (the Gaussians seen from the mirrored
  camera, not from the ray's own origin: a parallax the bench row measures);
* the rest (hidden in the mirrored view, misses off the mirror grid, weather geometry, rays going
  down into the water) are left to the tracer: the colours baked onto the fused mesh, the sky.

`MirroredTracer` is the frame's `RayQueries` with that lookup in front of its shading: the flood
traces its reflection and refraction rays through it (`SplatAppearance.mirrored_view`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import Camera
from .splat_scene import shade_surfaces  # splat_scene imports this module lazily: no cycle

ALIGN_PX = 0.5
"""A ray is one of the mirrored camera's rays when its origin and its hit (or its direction, for
a miss) project within this many pixels of each other: calm water's reflections do to float32
rounding (~1e-4 px), a wave's tilt of 1e-3 rad moves the hit by a pixel at ~1 px/mrad."""


def mirrored_camera(camera: Camera, normal: np.ndarray, offset: float) -> Camera:
    """`camera` reflected in the plane n.x = offset: centre and axes mirrored (an improper
    rotation, as a mirror's image is: its pixel p's ray is the reflection of camera's pixel p's
    ray). Its intrinsics are camera's."""
    import dataclasses

    n = np.asarray(normal, np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    m = np.eye(4)
    m[:3, :3] -= 2.0 * np.outer(n, n)
    m[:3, 3] = 2.0 * float(offset) * n
    return dataclasses.replace(camera, c2w=m @ camera.c2w, velocity_m_s=None)


@dataclass(frozen=True)
class MirroredImage:
    """The splat seen from `camera`, the frame camera mirrored in the plane n.x = offset, with only
    its Gaussians above the plane; row-major over camera's pixels (N = H W): color (N, 3) linear
    radiance of the splat itself (un-premultiplied), alpha (N,), depth (N,) its median depth along
    the mirrored rays (inf: T never crosses 1/2); tol_m: how far a fused-mesh hit may lie from
    that depth and still be the splat's surface there."""

    camera: Camera
    normal: np.ndarray
    offset: float
    color: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    tol_m: float


def clipped_above(model, normal: np.ndarray, offset: float):
    """The `SplatModel` of the Gaussians whose centre lies above the plane n.x = offset (n made
    unit first, as `mirrored_camera` does: offset is along the unit normal). Kept on `model` for
    the last plane asked: a calm flood's every frame asks for the same one, and a fresh copy each
    frame was a gather of every Gaussian's parameters (and, with the level of detail on, a new
    model whose cells were built again)."""
    from ..raster.splats import SplatModel

    n = np.asarray(normal, np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    key = (n.tobytes(), float(offset))  # the unit normal: one plane, one key, however it is scaled
    kept = model.__dict__.get("_clipped_above")
    if kept is not None and kept[0] == key:
        return kept[1]
    keep = np.flatnonzero(model.means.astype(np.float64) @ n > float(offset))
    clipped = SplatModel(model.means[keep], model.scales[keep], model.quats[keep], model.opacities[keep], model.sh[keep],
                         model.sh_rotation)
    object.__setattr__(model, "_clipped_above", (key, clipped))
    return clipped


def mirrored_image(model, camera: Camera, normal: np.ndarray, offset: float, *, settings, tol_m: float) -> MirroredImage:
    """Render the splat above the plane from the mirrored camera (`raster.splats.rasterize_splats`)."""
    from ..raster.splats import rasterize_splats

    cam = mirrored_camera(camera, normal, offset)
    img = rasterize_splats(clipped_above(model, normal, offset), cam, settings=settings)
    return MirroredImage(cam, np.asarray(normal, np.float64), float(offset), img.linear_color().reshape(-1, 3),
                         img.alpha.reshape(-1).astype(np.float32), img.median_depth.reshape(-1).astype(np.float32),
                         float(tol_m))


def reflected_gaussians(model, normal: np.ndarray, offset: float):
    """The reference of the mirrored view: the Gaussians above the plane n.x = offset
    (`clipped_above`), themselves reflected in it (H = I - 2 n n^T: means H x + 2 offset n;
    covariance H R S R^T H, which the proper rotation q' = q_n q gives: the half-turn about n
    is R_n = 2 n n^T - I = -H, and (-H R) S (-H R)^T = H R S R^T H; the SH read through H,
    sh_rotation H), as a `SplatModel` to render from the frame's own camera: its image IS the
    reflection (no mirrored camera, no improper rotation in the rasterizer)."""
    from ..raster.splats import SplatModel, quat_multiply

    n = np.asarray(normal, np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    above = clipped_above(model, n, offset)
    h = np.eye(3) - 2.0 * np.outer(n, n)
    quats = quat_multiply(np.array([0.0, *n])[None], above.quats.astype(np.float64))
    return SplatModel(above.means.astype(np.float64) @ h.T + 2.0 * float(offset) * n, above.scales, quats,
                      above.opacities, above.sh, model.sh_rotation @ h)


def _project(cam: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`Camera.project` of world points (M, 3) -> u, v, z (M,) (z <= 0: behind the camera, u and v
    then undefined). A direction's vanishing point is the projection of the camera centre plus it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        uv, z = cam.project(points)
    return uv[:, 0], uv[:, 1], z


def _pixel(cam: Camera, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Row-major pixel ids of pixel coordinates (-1 off the image or behind the camera)."""
    ok = (z > 0) & (u >= 0) & (v >= 0) & (u < cam.width) & (v < cam.height)
    px = np.clip(np.floor(np.where(ok, u, 0)), 0, cam.width - 1).astype(np.int64)
    py = np.clip(np.floor(np.where(ok, v, 0)), 0, cam.height - 1).astype(np.int64)
    return np.where(ok, py * cam.width + px, -1)


def mirror_candidates(normal: np.ndarray, dirs: np.ndarray, hits, *, own_faces: int) -> np.ndarray:
    """Ids of the rays the mirrored view may answer: those leaving upward (into the mirrored
    view's half-space) that miss or hit the scene's own faces (weather geometry is the tracer's)."""
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    cand = np.flatnonzero(d @ np.asarray(normal, np.float64) > 0)
    return cand[~hits.hit[cand] | (hits.face[cand] < own_faces)]


def mirror_lookup(view: MirroredImage, origins: np.ndarray, dirs: np.ndarray, hits, sky, *,
                  own_faces: int, cand: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which of N rays take their colour from the mirrored view, and that colour (see the module
    docstring). origins, dirs (N, 3); hits: their closest hits (faces >= own_faces are weather
    geometry, left to the tracer); sky: callable dirs (K, 3) -> (K, 3) radiance along them;
    cand: `mirror_candidates` when the caller has them.
    -> (ok (N,) bool, rgb (N, 3) float32 (zeros where not ok), surface (N,) bool: ok rays whose
    colour is the splat's surface at their scene hit, for the surface layers to shade)."""
    n = len(dirs)
    ok = np.zeros(n, bool)
    surface = np.zeros(n, bool)
    rgb = np.zeros((n, 3), np.float32)
    d = np.asarray(dirs).reshape(-1, 3)
    if cand is None:
        cand = mirror_candidates(view.normal, d, hits, own_faces=own_faces)
    if len(cand) == 0:
        return ok, rgb, surface
    cam = view.camera
    # only the candidates in float64 (the conversion is exact: the same values as converting all)
    o = np.broadcast_to(np.asarray(origins).reshape(-1, 3), d.shape)[cand].astype(np.float64)
    dc, hc = d[cand].astype(np.float64), hits.hit[cand]
    q = np.asarray(hits.point)[cand].astype(np.float64)
    uo, vo, zo = _project(cam, o)
    uq, vq, zq = _project(cam, q)
    miss = np.flatnonzero(~hc)
    if len(miss):  # a miss: its direction's vanishing point
        uq[miss], vq[miss], zq[miss] = _project(cam, cam.origin + dc[miss])
    pix_o = _pixel(cam, uo, vo, zo)
    aligned = (pix_o >= 0) & (zq > 0) & (np.hypot(uq - uo, vq - vo) <= ALIGN_PX)
    # the mirrored camera's own ray: the splat over the sky along it, as the primary view shows it
    ia = np.flatnonzero(aligned)
    if len(ia):
        p = pix_o[ia]
        a = view.alpha[p, None]
        rgb[cand[ia]] = view.color[p] * a + (1.0 - a) * sky(np.ascontiguousarray(dc[ia], np.float32))
        ok[cand[ia]] = True
        surface[cand[ia]] = hc[ia] & (view.alpha[p] >= 0.5)
    # another upward ray: its fused-mesh hit, where the mirrored camera sees the splat at its depth
    ib = np.flatnonzero(~aligned & hc)
    if len(ib):
        p = _pixel(cam, uq[ib], vq[ib], zq[ib])
        dist = np.linalg.norm(q[ib] - cam.origin, axis=1)
        med = np.where(p >= 0, view.depth[np.maximum(p, 0)], np.inf)
        agree = np.flatnonzero(np.abs(med - dist) <= view.tol_m)
        rows = cand[ib[agree]]
        rgb[rows] = view.color[p[agree]]
        ok[rows] = True
        surface[rows] = True
    return ok, rgb, surface


class MirroredTracer:
    """`tracer` (the frame's `contracts.RayQueries`) with `mirror_lookup` in front of its shading:
    rays that the mirrored view answers take its colour (then the surface layers, a wet film or
    snow on the hit, as on any hit), the rest are the tracer's. Everything else is the tracer's.

    `view` is the `MirroredImage`, or a callable () -> it that renders it on the first batch with
    a candidate ray (`mirror_candidates`): a frame whose water reflects nothing upward (no water
    in view, only refraction) renders no second view. `normal` is the plane's (needed before the
    view exists)."""

    def __init__(self, tracer, view, surface_normals=None, *, normal: np.ndarray | None = None):
        self._tracer = tracer
        self._view = view
        self._normal = view.normal if isinstance(view, MirroredImage) else np.asarray(normal, np.float64)
        self._surface_normals = surface_normals
        self._last = None  # (dirs, hits, mirror_lookup of them): `_lookup`

    @property
    def view(self) -> MirroredImage:
        """The mirrored render (rendered now if it was deferred)."""
        if not isinstance(self._view, MirroredImage):
            self._view = self._view()
        return self._view

    def __getattr__(self, name):
        return getattr(self._tracer, name)

    def own_rays(self, origins: np.ndarray, dirs: np.ndarray, hits) -> np.ndarray:
        """(N,) bool: the rays the mirrored view answers (`mirror_lookup`), which a frame's screen
        cache must leave to it (`weather.flood.water._screen_reuse`)."""
        found = self._lookup(origins, dirs, hits)
        return np.zeros(len(dirs), bool) if found is None else found[0].copy()

    def _lookup(self, origins: np.ndarray, dirs: np.ndarray, hits):
        """`mirror_lookup` of a batch (None: no candidate ray, the view not rendered), kept for the
        batch last asked: the flood asks `own_rays` and then `shade_hits` of the same arrays."""
        last = self._last
        if last is not None and last[0] is dirs and last[1] is hits:
            return last[2]
        tr = self._tracer
        cand = mirror_candidates(self._normal, dirs, hits, own_faces=tr.scene.n_faces)
        found = None if len(cand) == 0 else mirror_lookup(self.view, origins, dirs, hits, tr.sky,
                                                          own_faces=tr.scene.n_faces, cand=cand)
        self._last = (dirs, hits, found)
        return found

    def shade_hits(self, origins: np.ndarray, dirs: np.ndarray, hits, *, known: np.ndarray | None = None,
                   out: np.ndarray | None = None) -> np.ndarray:
        """`RayQueries.shade_hits`, the mirrored view first (rays `known` stay as `out` holds them)."""
        tr = self._tracer
        found = self._lookup(origins, dirs, hits)
        if found is None:  # nothing leaves upward: the view is not needed (not rendered)
            return tr.shade_hits(origins, dirs, hits, known=known, out=out)
        ok, rgb, surface = (a.copy() for a in found)
        if known is not None:
            ok &= ~known
        if not ok.any():
            return tr.shade_hits(origins, dirs, hits, known=known, out=out)
        out = np.zeros((len(dirs), 3), np.float32) if out is None else out
        ob = np.broadcast_to(origins, np.shape(dirs))
        srf = np.flatnonzero(ok & surface)
        if tr.surface_layers and len(srf):
            sub = hits.take(srf)
            if self._surface_normals is not None:
                sub = self._surface_normals(sub)
            rgb[srf] = shade_surfaces(tr, np.ascontiguousarray(ob[srf]), np.ascontiguousarray(dirs[srf]), sub,
                                      tr.labels_of(sub), rgb[srf])
        out[ok] = rgb[ok]
        return tr.shade_hits(origins, dirs, hits, known=ok if known is None else (known | ok), out=out)

    def radiance(self, origins: np.ndarray, dirs: np.ndarray, *, tmax=np.inf):
        """`RayQueries.radiance` with this shading: trace, shade, attenuate -> (rgb, hits)."""
        hits = self.intersect(origins, dirs, tmax=tmax)
        ob = np.broadcast_to(origins, dirs.shape)
        rgb = self.shade_hits(ob, dirs, hits)
        return self.attenuate(rgb, ob, dirs, hits.t), hits
