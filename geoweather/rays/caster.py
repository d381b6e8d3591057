"""`RayCaster`: closest-hit and occlusion queries over a triangle mesh, through Embree.

One class hides which Embree binding answers (Open3D's `RaycastingScene`, multi-threaded, or
embreex); a plain numpy backend (Moller-Trumbore over every triangle) defines "correct" for tests.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import EMBREE_DTYPE, RAY_OFFSET_FACTOR
from ..jit import embree_threads
from .kernels import finish_hits, near_origin, pack_rays, take_hits

BACKENDS = ("open3d", "embreex", "numpy")


@dataclass(frozen=True)
class Hits:
    """Closest hits of N rays. Misses have t = inf, face = -1, normal = 0."""

    t: np.ndarray  # (N,) float32, distance along the (unit) ray; inf on a miss
    face: np.ndarray  # (N,) int64, triangle index into the caster's mesh; -1 on a miss
    bary: np.ndarray  # (N, 2) float32, barycentrics (u, v) of the hit in its triangle
    normal: np.ndarray  # (N, 3) float32, unit geometric normal of the hit triangle (winding)
    point: np.ndarray  # (N, 3) float32, origin + t * dir (zeros on a miss)

    @property
    def hit(self) -> np.ndarray:
        """(N,) bool."""
        return self.face >= 0

    def __len__(self) -> int:
        return self.t.shape[0]

    def take(self, idx: np.ndarray) -> "Hits":
        """The hits at idx: a bool mask (N,) or integer ids (K,) (a copy, as numpy indexing)."""
        a = np.asarray(idx)
        if a.dtype == np.bool_ and a.shape == self.t.shape:
            a = np.flatnonzero(a)
        if a.ndim == 1 and a.dtype.kind in "iu" and self.bary.ndim == 2 and self.bary.shape[1:] == (2,) \
                and self.normal.shape[1:] == (3,) and self.point.shape[1:] == (3,):
            return Hits(*take_hits(a.astype(np.int64, copy=False), self.t, self.face, self.bary, self.normal, self.point))
        return self.take_reference(idx)

    def take_reference(self, idx: np.ndarray) -> "Hits":
        """`take` by numpy indexing: its definition."""
        return Hits(self.t[idx], self.face[idx], self.bary[idx], self.normal[idx], self.point[idx])


def _as_rays(origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 views of origins and dirs: a shared row (a camera centre, the sun's
    direction) stays a broadcast view; backends that need contiguous rays make them."""
    dirs = np.asarray(dirs, dtype=EMBREE_DTYPE).reshape(-1, 3)
    origins = np.asarray(origins, dtype=EMBREE_DTYPE).reshape(-1, 3)
    n = max(len(dirs), len(origins))
    return np.broadcast_to(origins, (n, 3)), np.broadcast_to(dirs, (n, 3))


class RayCaster:
    """Embree over one triangle mesh.

    vertices: (V, 3) float32; faces: (F, 3) int. Degenerate (zero-area) triangles are kept in
    the index space (face ids stay those of the input) but can never be hit.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, backend: str = "auto"):
        self.vertices = np.ascontiguousarray(vertices, dtype=EMBREE_DTYPE).reshape(-1, 3)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ValueError("RayCaster: face index out of range of the vertices")
        if not np.isfinite(self.vertices).all():
            raise ValueError("RayCaster: non-finite vertex coordinates")
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        # Degenerate triangles: a zero normal would be NaN after division; they are never hit.
        self.face_normals = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0).astype(
            np.float32
        )
        if backend == "auto":
            backend = "open3d"  # measured fastest here (both cores); see `geoweather bench`
        if backend not in BACKENDS:
            raise ValueError(f"RayCaster: unknown backend {backend!r} (one of {BACKENDS})")
        self.backend = backend
        self._impl = _BACKEND_CLASSES[backend](self.vertices, self.faces)

    def __reduce__(self):
        # Embree's BVH cannot be pickled: a caster travels (to a worker process) as its mesh and
        # backend, and is built again where it is unpickled.
        return (_rebuild_caster, (self.vertices, self.faces, self.backend))

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, *, tmax: float | np.ndarray = np.inf) -> Hits:
        """Closest hit along each ray. origins: (N, 3) or (3,); dirs: (N, 3) float32, unit."""
        dirs = np.ascontiguousarray(dirs, dtype=EMBREE_DTYPE).reshape(-1, 3)
        n = dirs.shape[0]
        if n == 0 or self.n_faces == 0:
            return _misses(n)
        o = np.asarray(origins, dtype=EMBREE_DTYPE).reshape(-1, 3)
        shared = o.shape[0] == 1  # one camera centre for every ray: never materialised
        t, prim, bary = self._impl.intersect(o if not shared else np.broadcast_to(o, dirs.shape), dirs)
        tmax_arr = np.asarray(tmax, dtype=np.float32).reshape(-1)
        t, face, normal, point = finish_hits(t, prim, tmax_arr, o, dirs, self.face_normals)
        hits = Hits(t, face, bary.astype(np.float32, copy=False), normal, point)
        return self._past_own_surface(o, dirs, hits, tmax_arr)

    def _past_own_surface(self, o: np.ndarray, dirs: np.ndarray, hits: Hits, tmax: np.ndarray) -> Hits:
        """Hard case: an origin lying on a surface (a camera placed exactly on the road, z = 0).
        Embree reports that surface at t ~ 0 for every direction, the sky-bound rays too. A hit
        closer than the spawn offset (`spawn_ray`'s, scaled to the origin's coordinates) that the
        ray leaves through its front side (d . n > 0) is the origin's own surface: the ray is
        cast again from the origin offset along that normal, as a secondary ray would be. Rays
        that enter the surface (d . n <= 0) keep their hit at ~0: the camera is in the surface."""
        near = near_origin(o, hits.t, RAY_OFFSET_FACTOR)  # one pass: secondary rays have an origin each
        if not near.any():
            return hits
        idx = np.flatnonzero(near)
        leaving = np.einsum("ij,ij->i", hits.normal[idx], dirs[idx]) > 0
        idx = idx[leaving]
        if len(idx) == 0:
            return hits
        from .spawn import spawn_ray

        ob = o[idx] if len(o) > 1 else np.broadcast_to(o, (len(idx), 3))
        o2 = spawn_ray(ob, hits.normal[idx], dirs[idx])
        tm = tmax[idx] if len(tmax) > 1 else tmax
        t2, prim2, bary2 = self._impl.intersect(np.ascontiguousarray(o2), np.ascontiguousarray(dirs[idx]))
        t2, f2, n2, p2 = finish_hits(t2, prim2, np.ascontiguousarray(tm, np.float32), o2, np.ascontiguousarray(dirs[idx]),
                                     self.face_normals)
        out = Hits(hits.t.copy(), hits.face.copy(), hits.bary.copy(), hits.normal.copy(), hits.point.copy())
        out.t[idx], out.face[idx], out.bary[idx], out.normal[idx], out.point[idx] = t2, f2, bary2, n2, p2
        return out

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, *, tmax: float | np.ndarray = np.inf) -> np.ndarray:
        """Whether anything lies on each ray within (0, tmax). -> (N,) bool."""
        origins, dirs = _as_rays(origins, dirs)
        n = dirs.shape[0]
        if n == 0 or self.n_faces == 0:
            return np.zeros(n, dtype=bool)
        tmax = np.broadcast_to(np.asarray(tmax, dtype=np.float32).reshape(-1), (n,))
        return self._impl.occluded(origins, dirs, tmax)


def _misses(n: int) -> Hits:
    return Hits(
        np.full(n, np.inf, np.float32),
        np.full(n, -1, np.int64),
        np.zeros((n, 2), np.float32),
        np.zeros((n, 3), np.float32),
        np.zeros((n, 3), np.float32),
    )


def _rebuild_caster(vertices: np.ndarray, faces: np.ndarray, backend: str) -> "RayCaster":
    return RayCaster(vertices, faces, backend=backend)


class _Open3DBackend:
    """Open3D's RaycastingScene: Embree with both cores."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import open3d as o3d
        import open3d.core as o3c

        self._o3c = o3c
        # nthreads: the process's thread budget (`jit.limit_threads`; 0 = every core), for the
        # BVH build here and for every query below.
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=embree_threads())
        if len(faces):
            self.scene.add_triangles(o3c.Tensor(vertices), o3c.Tensor(faces.astype(np.uint32)))
            # Open3D builds its BVH lazily, on the first query: build it now, so that its cost
            # lands in preparation and not in the first frame.
            self.scene.test_occlusions(o3c.Tensor(np.zeros((1, 6), np.float32)), nthreads=embree_threads())

    def _rays(self, origins, dirs):
        # one parallel pass into Open3D's (N, 6) layout, shared without a copy (the array lives
        # until the query returns)
        return self._o3c.Tensor.from_numpy(pack_rays(origins, dirs))

    def intersect(self, origins, dirs):
        r = self.scene.cast_rays(self._rays(origins, dirs), nthreads=embree_threads())
        # Open3D marks a miss with t = inf (and an invalid id): finish_hits reads t.
        return r["t_hit"].numpy(), r["primitive_ids"].numpy(), r["primitive_uvs"].numpy()

    def occluded(self, origins, dirs, tmax):
        # test_occlusions takes one tfar: split rays by distinct tmax only when they differ.
        if np.all(tmax == tmax[0]):
            tfar = float(tmax[0]) if np.isfinite(tmax[0]) else float("inf")
            return self.scene.test_occlusions(self._rays(origins, dirs), tfar=tfar, nthreads=embree_threads()).numpy().astype(bool)
        # Per-ray tmax: scale each direction by its tmax so that tfar = 1 means "up to tmax".
        finite = np.isfinite(tmax)
        out = np.zeros(len(tmax), dtype=bool)
        if (~finite).any():
            out[~finite] = self.scene.test_occlusions(
                self._rays(origins[~finite], dirs[~finite]), tfar=float("inf"), nthreads=embree_threads()
            ).numpy()
        if finite.any():
            scaled = dirs[finite] * tmax[finite, None]
            out[finite] = self.scene.test_occlusions(
                self._rays(origins[finite], scaled.astype(np.float32)), tfar=1.0, nthreads=embree_threads()
            ).numpy()
        return out


class _EmbreexBackend:
    """embreex: Embree on one thread per call (it releases the GIL)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self.scene = rtcs.EmbreeScene()
        if len(faces):
            TriangleMesh(self.scene, vertices[faces])

    def intersect(self, origins, dirs):
        r = self.scene.run(np.ascontiguousarray(origins), np.ascontiguousarray(dirs), output=1)
        t = r["tfar"].astype(np.float32)
        t[r["geomID"] < 0] = np.inf  # embreex leaves tfar at its initial value on a miss
        return t, r["primID"], np.stack([r["u"], r["v"]], axis=1)

    def occluded(self, origins, dirs, tmax):
        dists = np.where(np.isfinite(tmax), tmax, np.float32(3.0e38)).astype(np.float32)
        origins, dirs = np.ascontiguousarray(origins), np.ascontiguousarray(dirs)
        r = self.scene.run(origins, dirs, dists=dists, query="OCCLUDED")
        return np.asarray(r) >= 0


class _NumpyBackend:
    """Moller-Trumbore against every triangle, in chunks: the reference, O(rays x triangles)."""

    CHUNK_ELEMS = 4_000_000  # rays x triangles per chunk, bounds memory to ~100 MB

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        tri = vertices[faces].astype(np.float64)
        self.v0 = tri[:, 0]
        self.e1 = tri[:, 1] - tri[:, 0]
        self.e2 = tri[:, 2] - tri[:, 0]

    def _closest(self, origins, dirs):
        n, m = len(dirs), len(self.v0)
        best_t = np.full(n, np.inf)
        best_f = np.full(n, -1, np.int64)
        best_uv = np.zeros((n, 2))
        step = max(1, self.CHUNK_ELEMS // max(m, 1))
        for s in range(0, n, step):
            o = origins[s : s + step, None, :].astype(np.float64)
            d = dirs[s : s + step, None, :].astype(np.float64)
            p = np.cross(d, self.e2[None])
            det = np.einsum("rfk,fk->rf", p, self.e1)
            # det ~ 0: the ray is parallel to the triangle's plane (or the triangle is degenerate)
            ok = np.abs(det) > 1e-12
            inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
            tv = o - self.v0[None]
            u = np.einsum("rfk,rfk->rf", tv, p) * inv
            q = np.cross(tv, self.e1[None])
            v = np.einsum("rfk,rfk->rf", d, q) * inv
            t = np.einsum("fk,rfk->rf", self.e2, q) * inv
            valid = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            t = np.where(valid, t, np.inf)
            j = np.argmin(t, axis=1)
            rows = np.arange(len(j))
            tj = t[rows, j]
            hit = np.isfinite(tj)
            best_t[s : s + step] = tj
            best_f[s : s + step] = np.where(hit, j, -1)
            best_uv[s : s + step] = np.stack([u[rows, j], v[rows, j]], 1) * hit[:, None]
        return best_t, best_f, best_uv

    def intersect(self, origins, dirs):
        t, f, uv = self._closest(origins, dirs)
        return t.astype(np.float32), np.maximum(f, 0), uv.astype(np.float32)

    def occluded(self, origins, dirs, tmax):
        t, _, _ = self._closest(origins, dirs)
        return t < tmax


_BACKEND_CLASSES = {"open3d": _Open3DBackend, "embreex": _EmbreexBackend, "numpy": _NumpyBackend}
