"""The Embree floor of a frame: a tracer that records every ray batch a frame casts, and the
bare backend re-casting them (the fog frame's and the flood frame's floors are both this)."""
from __future__ import annotations

import numpy as np


def _copy(tmax):
    return tmax if np.isscalar(tmax) else np.array(tmax)


class RecordingTracer:
    """Wraps a Tracer: forwards everything, and keeps a copy of every ray batch it casts, as
    (kind, origins, dirs, tmax), kind "intersect" or "occluded"."""

    def __init__(self, tracer):
        self._t = tracer
        self.calls: list[tuple[str, np.ndarray, np.ndarray, float | np.ndarray]] = []

    def __getattr__(self, name):
        return getattr(self._t, name)

    def intersect(self, origins, dirs, *, tmax=np.inf):
        self.calls.append(("intersect", np.array(np.broadcast_to(origins, np.shape(dirs))), np.array(dirs), _copy(tmax)))
        return self._t.caster.intersect(origins, dirs, tmax=tmax)

    def occluded(self, origins, dirs, *, tmax=np.inf):
        self.calls.append(("occluded", np.array(np.broadcast_to(origins, np.shape(dirs))), np.array(dirs), _copy(tmax)))
        return self._t.caster.occluded(origins, dirs, tmax=tmax)

    def shade_hits(self, origins, dirs, hits, **kw):
        return type(self._t).shade_hits(self, origins, dirs, hits, **kw)

    def _shade_hits(self, origins, dirs, hits, depth=None):
        return type(self._t)._shade_hits(self, origins, dirs, hits, depth)

    def shade_primary(self, camera, origins, dirs, hits, **kw):  # the primary hits' shadow rays are cast here
        return type(self._t).shade_primary(self, camera, origins, dirs, hits, **kw)

    def radiance(self, origins, dirs, *, tmax=np.inf):
        return type(self._t).radiance(self, origins, dirs, tmax=tmax)



def recorded_rays(tracer, cam, *, t: float = 0.0) -> list[tuple]:
    """Every ray batch one frame of `cam` casts, as (kind, origins (N, 3), dirs (N, 3), tmax), kind
    "intersect" or "occluded" (contiguous copies, ready for the bare backend)."""
    from ..render.compositor import render_frame
    rec = RecordingTracer(tracer)
    render_frame(rec, cam, t=t)
    return [(k, np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32), m) for k, o, d, m in rec.calls]


def embree_floor_s(caster, calls) -> float:
    """Wall time of the bare backend (Embree, without geoweather's hit bookkeeping) answering
    the recorded batches once, each with its own tmax: the floor of the rays a frame actually
    casts. A bounded intersect batch is timed unbounded (the backends' intersect takes no tmax;
    every intersect the frames cast today is unbounded)."""
    import time

    impl = caster._impl
    bounds = [np.broadcast_to(np.asarray(m, np.float32), (len(d),)).copy() if k == "occluded" else None
              for k, _, d, m in calls]
    t0 = time.perf_counter()
    for (kind, o, d, _), m in zip(calls, bounds):
        if kind == "intersect":
            impl.intersect(o, d)
        else:
            impl.occluded(o, d, m)
    return time.perf_counter() - t0
