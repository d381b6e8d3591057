"""`Tracer`: the scene plus its weathers' geometry, surface layers and media, as ray questions.

Built once per (scene, prepared weathers); every primary and secondary ray of every frame goes
through it, so a reflected ray is shaded exactly like a primary hit, with fog on its segment.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..conventions import LABELS
from ..jit import numba
from ..rays import Hits, RayCaster
from ..rays.kernels import row_index
from ..scene import Scene
from ..contracts import ExtraGeometry
from ..weather.base import WeatherLayer, shade_seen

SKY = LABELS["sky"]
BACKGROUND = LABELS["background"]


class Tracer:
    """The frame's ray questions (`contracts.RayQueries`): the scene mesh plus every weather's
    geometry in one Embree caster, each hit shaded by its owner and the surface layers, and the
    media on every segment."""

    def __init__(self, scene: Scene, layers: Sequence[WeatherLayer] = ()):
        self.scene = scene
        self.layers = list(layers)
        self.extras: list[ExtraGeometry] = [g for layer in self.layers for g in layer.geometry()]
        if self.extras:
            verts, faces, labels = [scene.vertices], [scene.faces], [scene.face_labels]
            offset = len(scene.vertices)
            self.extra_starts = []
            start = scene.n_faces
            for g in self.extras:
                verts.append(np.asarray(g.vertices, np.float32))
                faces.append(np.asarray(g.faces, np.int64) + offset)
                labels.append(np.full(len(g.faces), g.label, np.uint8))
                offset += len(g.vertices)
                self.extra_starts.append(start)
                start += len(g.faces)
            self.caster = RayCaster(np.concatenate(verts), np.concatenate(faces), backend=scene.backend)
            self.face_labels = np.concatenate(labels)
        else:
            self.extra_starts = []
            self.caster = scene.caster
            self.face_labels = scene.face_labels
        # face_labels with the sky appended: a miss's face -1 indexes it (`labels_of`, one gather)
        self._labels_and_sky = np.append(np.asarray(self.face_labels, np.uint8), np.uint8(SKY))
        self.media = [layer.medium for layer in self.layers if layer.medium is not None]
        self.surface_layers = [
            layer for layer in self.layers if type(layer).shade_surface is not WeatherLayer.shade_surface
        ]

    # --- ray queries -----------------------------------------------------------------------
    def intersect(self, origins, dirs, *, tmax=np.inf) -> Hits:
        return self.caster.intersect(origins, dirs, tmax=tmax)

    def occluded(self, origins, dirs, *, tmax=np.inf) -> np.ndarray:
        return self.caster.occluded(origins, dirs, tmax=tmax)

    def labels_of(self, hits: Hits) -> np.ndarray:
        """(N,) uint8 class of each hit; sky for misses (face -1, `Hits`: the appended sky entry;
        an empty scene has only that). `labels_of_reference` is its definition."""
        return self._labels_and_sky.take(hits.face)

    def labels_of_reference(self, hits: Hits) -> np.ndarray:
        """`labels_of` by masks: each hit's face label, sky where face < 0."""
        if len(self.face_labels) == 0:  # an empty scene: everything is sky
            return np.full(len(hits), SKY, np.uint8)
        lab = self.face_labels[np.where(hits.hit, hits.face, 0)]
        return np.where(hits.hit, lab, SKY).astype(np.uint8)

    def seen_labels(self, hits: Hits, labels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """labels (N,) of a primary pass with what its misses show: "background" where a ray
        missed the mesh but the appearance shows something past it at a finite distance (depth
        (N,), as `shade_hits` wrote it: a field run's outer shell), sky where it shows the sky.
        labels itself (not a copy) where the appearance shows only the sky past its mesh."""
        if self.shows_past_mesh is None:
            return labels
        past = ~hits.hit & np.isfinite(depth)
        if not past.any():
            return labels
        return np.where(past, np.uint8(BACKGROUND), labels).astype(np.uint8, copy=False)

    # --- shading ----------------------------------------------------------------------------
    def sky(self, dirs: np.ndarray) -> np.ndarray:
        """Sky radiance (N, 3) float32 along unit dirs (N, 3): the sky's own kernel
        (`Sky.radiance_fast`; `Sky.radiance` is its numpy reference)."""
        return self.scene.sky.radiance_fast(dirs, self.scene.up)

    @property
    def fused_shading(self) -> bool:
        """One appearance shades every hit and nothing changes it after (no extra geometry, no
        surface layers): its fused kernels then answer misses with the sky and skip known rays."""
        return not self.extras and not self.surface_layers and self.scene.appearance.fused_sky

    def _owners(self, face: np.ndarray) -> np.ndarray:
        """0 for scene faces, k + 1 for faces of extra geometry k."""
        if not self.extra_starts:
            return np.zeros(len(face), np.int64)
        return np.searchsorted(np.asarray(self.extra_starts), face, side="right")

    def albedo(self, hits: Hits) -> np.ndarray:
        """Surface colour (N, 3) of hits (all hit), for weathers that need it (snow)."""
        if not self.extras:  # one owner: no per-owner copies of the hits
            return self.scene.appearance.albedo(hits)
        out = np.zeros((len(hits), 3), np.float32)
        owner = self._owners(hits.face)
        for k in range(len(self.extras) + 1):
            sel = owner == k
            if not sel.any():
                continue
            if k == 0:
                out[sel] = self.scene.appearance.albedo(hits.take(sel))
            else:
                g = self.extras[k - 1]
                sub = hits.take(sel)
                local = Hits(sub.t, sub.face - self.extra_starts[k - 1], sub.bary, sub.normal, sub.point)
                out[sel] = g.albedo(local) if g.albedo is not None else 1.0
        return out

    def shade_hits(self, origins: np.ndarray, dirs: np.ndarray, hits: Hits, *,
                   known: np.ndarray | None = None, out: np.ndarray | None = None,
                   depth: np.ndarray | None = None) -> np.ndarray:
        """Radiance leaving each hit toward its ray's origin, sky where it missed (or what the
        appearance shows past its mesh: `_misses`); no media.

        origins, dirs: (N, 3) float32 (origins may be a broadcast view). known (N,) bool: rays
        whose radiance `out` (N, 3) float32 already holds (a secondary ray reusing the frame's
        shading): left as they are, not shaded. depth (N,) float32, the hits' distances: where
        the appearance places what a miss shows, its distance is written there (a primary
        pass's depth). -> (N, 3) float32 (`out` when given).
        """
        if known is not None and out is None:
            raise ValueError("Tracer.shade_hits: known rays need the out array that holds them")
        if self.fused_shading:  # one fused pass: no gathers of hits, no scatter of the sky
            return self.scene.appearance.shade_sky(self, dirs, hits, out=out, known=known)
        if known is not None:  # the general path on the rays not known
            rest = np.flatnonzero(~known)
            if len(rest):
                sub = None if depth is None else depth[rest]
                out[rest] = self.shade_hits(_rows(origins, rest), dirs[rest], hits.take(rest), depth=sub)
                if depth is not None:
                    depth[rest] = sub
            return out
        rgb = self._shade_hits(origins, dirs, hits, depth)
        if out is None:
            return rgb
        out[:] = rgb
        return out

    def shade_primary(self, camera, origins: np.ndarray, dirs: np.ndarray, hits: Hits, *, particles=None):
        """A camera's primary rays (row-major over its pixels): -> (rgb (N, 3), depth (N,),
        labels (N,), front: `contracts.FrontLayer` or None, particles: `contracts.ParticleLayer`
        or None). An appearance with its own primary view (a splat, rasterized) gives all of
        them, and rasterizes `particles` (a list of `contracts.ParticleSplats`) in its own pass
        when it says so (`joint_particles`): the layer it returns; otherwise they are
        `shade_hits`, the hits' distances and their labels, no front layer, no particles."""
        primary = getattr(self.scene.appearance, "shade_primary", None)
        if primary is None:
            depth = hits.t.copy()
            return self.shade_hits(origins, dirs, hits, depth=depth), depth, self.labels_of(hits), None, None
        if particles and getattr(self.scene.appearance, "joint_particles", False):
            view = primary(self, camera, origins, dirs, hits, particles=particles)
        else:
            view = primary(self, camera, origins, dirs, hits)
        return view.rgb, view.depth, view.labels, getattr(view, "front", None), getattr(view, "particles", None)

    def _shade_hits(self, origins: np.ndarray, dirs: np.ndarray, hits: Hits,
                    depth: np.ndarray | None = None) -> np.ndarray:
        """`shade_hits` through each owner's `shade` and the surface layers (the general path)."""
        hit = hits.hit
        if not hit.any():  # all sky (an empty scene, or looking up): no surface work at all
            if self.shows_past_mesh is None:
                return self.sky(dirs)
            return self._misses(origins, dirs, np.arange(len(hits)), depth)
        if not self.extras:
            # One appearance for every ray; it returns finite junk for misses, replaced by sky.
            rgb = self.scene.appearance.shade(self, origins, dirs, hits)
        else:
            rgb = np.zeros((len(hits), 3), np.float32)
            owner = self._owners(np.where(hit, hits.face, 0))
            for k in range(len(self.extras) + 1):
                sel = np.flatnonzero((owner == k) & hit)
                if len(sel) == 0:
                    continue
                sub = hits.take(sel)
                o, d = _rows(origins, sel), gather_rows(dirs, sel)
                if k == 0:
                    rgb[sel] = self.scene.appearance.shade(self, o, d, sub)
                else:
                    g = self.extras[k - 1]
                    local = Hits(sub.t, sub.face - self.extra_starts[k - 1], sub.bary, sub.normal, sub.point)
                    rgb[sel] = g.shade(self, o, d, local)
        if self.surface_layers:
            labels = self.labels_of(hits)
            for layer in self.surface_layers:
                rgb = layer.shade_surface(self, origins, dirs, hits, labels, rgb)
        miss = np.flatnonzero(~hit)
        if len(miss):  # a sky pixel casts no secondary rays: the sky model answers it
            rgb[miss] = self._misses(origins, dirs, miss, depth)
        return rgb

    @property
    def shows_past_mesh(self):
        """The appearance's hook for what rays that miss the mesh show (`shade_misses`: a field
        scene's outer shell), or None: they show the sky."""
        return getattr(self.scene.appearance, "shade_misses", None)

    def _misses(self, origins: np.ndarray, dirs: np.ndarray, miss: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
        """Radiance (M, 3) of the rays `miss` (M,) that hit nothing: the sky, or what the scene's
        appearance shows past its mesh over that sky (`shade_misses(origins, dirs, sky)` ->
        (radiance, distance: inf where it shows the sky); a field scene's outer shell), its
        distance written into depth[miss] when given."""
        sky = self.sky(dirs[miss])
        beyond = self.shows_past_mesh
        if beyond is None:
            return sky
        rgb, t = beyond(_rows(origins, miss), dirs[miss], sky)
        if depth is not None:
            depth[miss] = t
        return rgb

    def attenuate(self, rgb: np.ndarray, origins: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Radiance after every medium along the segments (origins, dirs, dist): one medium by its
        own (fused) `attenuate`; several sharing the air composited together, interval by
        interval (`physics.media.composite_media`), in whatever order the weathers were given."""
        media = self._active_media()
        if len(media) <= 1:
            return media[0].attenuate(rgb, origins, dirs, dist) if media else rgb
        from ..physics.media import composite_layers, composite_media

        layers = _homogeneous_layers(media)
        if layers is not None:  # every one a homogeneous layer: the fused kernel
            return composite_layers(rgb, _origin_z(origins), np.asarray(dirs).reshape(-1, 3)[:, 2], dist, layers)
        return composite_media(media, rgb, origins, dirs, dist)

    def _active_media(self) -> list:
        """The media that change anything (a sigma of exactly 0 is clear air)."""
        return [m for m in self.media if getattr(m, "sigma", None) != 0.0]

    def attenuate_over(self, rgb: np.ndarray, color: np.ndarray, alpha: np.ndarray, origins: np.ndarray,
                       dirs: np.ndarray, dist: np.ndarray) -> None:
        """Over-composite a premultiplied layer (color (N, 3), alpha (N,), at distance dist (N,)
        along each ray, inf where alpha is 0) onto rgb (N, 3) float32 in place, fogged by every
        medium in front of it like a surface there: rgb (1 - a) + M(C) - (1 - a) M(0), M
        `attenuate` over [0, dist] (media are affine in the radiance, so this is T C + a S and
        needs no un-premultiplied colour). Homogeneous layers: one fused pass over the pixels with
        alpha > 0 (`physics.media.over_through_layers`, bit for bit the two `attenuate` calls);
        other media: the two calls, on those pixels only."""
        media = self._active_media()
        if not media:  # nothing in the air: where alpha is 0 the premultiplied colour is 0, exactly
            rgb *= 1.0 - alpha.reshape(-1, 1)
            rgb += color
            return
        from ..physics.media import over_through_layers

        layers = _homogeneous_layers(media)
        if layers is not None:
            over_through_layers(rgb, color, alpha, _origin_z(origins), np.asarray(dirs).reshape(-1, 3)[:, 2], dist, layers)
            return
        sel = np.flatnonzero(alpha.reshape(-1) > 0)
        o, d, dd = np.broadcast_to(origins, np.shape(dirs))[sel], np.asarray(dirs)[sel], np.asarray(dist).reshape(-1)[sel]
        c = np.asarray(color, np.float32).reshape(-1, 3)[sel]
        fogged = self.attenuate(c, o, d, dd)
        in_scatter = self.attenuate(np.zeros_like(c), o, d, dd)
        keep = 1.0 - alpha.reshape(-1)[sel, None]
        rgb[sel] = rgb[sel] * keep + (fogged - keep * in_scatter)

    def radiance(self, origins: np.ndarray, dirs: np.ndarray, *, tmax=np.inf) -> tuple[np.ndarray, Hits]:
        """Trace, shade and attenuate: what arrives at each origin along each ray.

        The secondary-ray workhorse (reflections): -> ((N, 3) radiance, hits).
        """
        hits = self.intersect(origins, dirs, tmax=tmax)
        o = np.broadcast_to(origins, dirs.shape)
        rgb, seen = shade_seen(self, o, dirs, hits)
        return self.attenuate(rgb, o, dirs, seen), hits

    def seen_distance(self, hits: Hits) -> np.ndarray:
        """The array `shade_hits(depth=...)` fills with how far each ray's radiance comes from (the
        distance every medium attenuates over): hits.t itself where the appearance shows only its
        mesh hits and the sky (mesh and splat scenes: nothing is written, nothing copied), else a
        float32 copy of it that `shade_hits` overwrites where a miss shows something past the mesh
        (a field run's shell, `shows_past_mesh`)."""
        if self.shows_past_mesh is None:
            return hits.t
        return np.array(hits.t, np.float32)


def _rows(origins: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """origins[sel]; for one origin broadcast to every ray (a camera's), the same broadcast view
    of len(sel) rows, not a gathered copy (shading takes broadcast origins)."""
    o = np.asarray(origins)
    if o.ndim == 2 and len(o) and o.strides[0] == 0:
        return np.broadcast_to(o[0], (len(sel), o.shape[1]))
    return gather_rows(o, sel)


def gather_rows(a: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """a[sel] for rows a (N, 3) float32 and integer ids sel (K,): one parallel pass (numba; numpy's
    fancy indexing of a frame's 10^5 rows was ~12 ms CPU a 1M-splat all-four frame in `_rows`,
    cProfile /work/s13/splat/prof.log), the same values (`gather_rows_reference`). Out-of-range
    ids raise IndexError as numpy does; other shapes and dtypes go through numpy."""
    a, idx = np.asarray(a), np.asarray(sel)
    if a.ndim != 2 or a.shape[1] != 3 or a.dtype != np.float32 or idx.ndim != 1 or idx.dtype.kind not in "iu":
        return gather_rows_reference(a, sel)
    out = np.empty((len(idx), 3), np.float32)
    if _gather_rows_kernel(a, idx.astype(np.int64, copy=False), out):
        raise IndexError(f"gather_rows: index out of range for {len(a)} rows")
    return out


@numba.njit(parallel=True, cache=True)
def _gather_rows_kernel(a, idx, out):
    """`gather_rows_reference` row by row -> the count of out-of-range ids."""
    n = a.shape[0]
    bad = 0
    for k in numba.prange(idx.shape[0]):
        i = row_index(idx[k], n)
        if i < 0:
            bad += 1
            continue
        for c in range(3):
            out[k, c] = a[i, c]
    return bad


def gather_rows_reference(a: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """`gather_rows` by numpy indexing: its definition."""
    return np.asarray(a)[sel]


def _homogeneous_layers(media: list) -> list | None:
    """Each medium's homogeneous-layer parameters (`layer()`), or None when any is not one."""
    layers = [m.layer() if hasattr(m, "layer") else None for m in media]
    return layers if all(x is not None for x in layers) else None


def _origin_z(origins: np.ndarray) -> np.ndarray:
    """The rays' origin heights (N,), or (1,) for one origin broadcast to every ray."""
    o = np.asarray(origins).reshape(-1, 3)
    return o[:1, 2] if o.strides[0] == 0 else o[:, 2]
