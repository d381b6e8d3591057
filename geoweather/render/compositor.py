"""The compositor: one frame from (tracer, camera, t, seed), stage by stage, timed."""
from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np

from ..cameras import Camera
from ..contracts import AARequest, FrameContext, ParticleLayer, ParticleSplats, SubSamples
from ..conventions import LABELS
from ..rays import Hits
from ..weather.base import WeatherLayer
from .antialias import from_tiles, requested_pixels, subpixel_offsets, to_tiles
from .frame import Frame, FrameBuffers
from .tracer import Tracer


@contextmanager
def _timed(timings: dict, stage: str):
    t0 = time.perf_counter()
    yield
    timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0


def render_frame(
    tracer: Tracer,
    camera: Camera,
    *,
    t: float = 0.0,
    seed: int = 0,
    supersample: int = 1,
    frame_index: int = 0,
    camera_velocity=None,
) -> Frame:
    """Render one frame: a pure function of (scene + weathers in `tracer`, camera, t, seed, and
    the camera's velocity in m/s, which only motion blur reads: None takes the camera's own,
    `camera.velocity_m_s`, which a path's cameras carry, else zero).

    Supersampled by s, colour and masks are the box filter of the s x s sub-samples; depth and
    labels are those of the ray through the pixel centre. For odd s that is sub-sample s // 2;
    for even s no sub-sample is centred (the middle ones are 1/(2s) px off on both axes), so the
    centre rays are traced as a frame of their own for depth and labels alone: primary hits, no
    shading, and each interface's `interface_depth_labels` (no particles or media, which change
    neither), a fraction of 1/s^2 of the supersampled cost."""
    if camera_velocity is None:
        camera_velocity = camera.velocity_m_s if camera.velocity_m_s is not None else (0.0, 0.0, 0.0)
    timings: dict[str, float] = {}
    s = int(supersample)
    cam = camera.resized(camera.width * s, camera.height * s) if s > 1 else camera
    fctx = dict(t=float(t), seed=int(seed), frame_index=frame_index,
                camera_velocity=tuple(float(v) for v in camera_velocity))
    joint = None
    if getattr(tracer.scene.appearance, "joint_particles", False):
        # a splat scene: the particles exist before its primary pass, which sorts them with its
        # own Gaussians (one sort)
        joint = _scene_pass_particles(tracer, FrameContext(tracer=tracer, camera=cam, **fctx), timings)
    buf, ctx, requests, joint_layer = _trace(tracer, cam, timings, particles=joint, **fctx)
    if requests:
        with _timed(timings, "aa"):
            antialias(tracer, cam, buf, requests, fctx)
    if tracer.media:
        with _timed(timings, "media"):
            apply_media(tracer, buf)
    if joint is not None:
        with _timed(timings, "particles"):
            if joint_layer is not None:
                composite_particles(tracer, buf, joint_layer)
    else:
        _particles_over(tracer, ctx, buf, timings)
    centre = None
    if s > 1 and s % 2 == 0:
        # Even supersampling: no sub-sample sits on the pixel centre; trace the centre rays.
        with _timed(timings, "centre_rays"):
            centre, _, _, _ = _trace(tracer, camera, {}, depth_labels_only=True, **fctx)
    with _timed(timings, "resolve"):
        frame = resolve(buf, s, timings=timings, index=frame_index, t=float(t), centre=centre)
    return frame


def _particles_over(tracer: Tracer, ctx: FrameContext, buf: FrameBuffers, timings: dict) -> None:
    """A mesh scene's particles: each layer's, rasterized depth-tested against the finished
    frame's depth and composited over it, layer by layer."""
    for layer in tracer.layers:
        if not _overrides(layer, "particles"):
            continue
        with _timed(timings, f"particles:{layer.name}"):
            part = layer.particles(ctx, buf)
            if isinstance(part, ParticleSplats):
                if len(part) == 0:  # none in view: nothing to draw
                    continue
                part = rasterize_splats(part, ctx.camera, buf.depth.reshape(buf.h, buf.w))
            if part is not None:
                composite_particles(tracer, buf, part)


def _scene_pass_particles(tracer: Tracer, ctx: FrameContext, timings: dict) -> list[ParticleSplats]:
    """The layers' particles before the frame's buffers exist, for a scene whose primary pass
    rasterizes them (`Appearance.joint_particles`: a splat) -> the particle Gaussians in view,
    for that pass. Layers are asked with buf=None: their particles are of (camera, t), not of the
    frame's pixels. A finished `ParticleLayer` is refused: that pass cannot depth-test it (it
    has no Gaussians to sort) and pasting it over the frame would draw it over the splat."""
    splats = []
    for layer in tracer.layers:
        if not _overrides(layer, "particles"):
            continue
        with _timed(timings, f"particles:{layer.name}"):
            part = layer.particles(ctx, None)
        if isinstance(part, ParticleSplats):
            if len(part):  # none in view: nothing to draw
                splats.append(part)
        elif part is not None:
            raise TypeError(f"weather layer {layer.name!r}: particles() returned a finished {type(part).__name__} on a "
                            "splat scene, which sorts particles with its own Gaussians: return ParticleSplats")
    return splats


def _trace(tracer: Tracer, cam: Camera, timings: dict, *, t: float, seed: int, frame_index: int,
           camera_velocity: tuple, depth_labels_only: bool = False,
           subsamples: SubSamples | None = None, dirs: np.ndarray | None = None,
           particles: list[ParticleSplats] | None = None,
           ) -> tuple[FrameBuffers, FrameContext, list[AARequest], ParticleLayer | None]:
    """Primary rays of `cam`, shaded, then every layer's interface: the frame's buffers before
    media and particles, what the interfaces ask the anti-aliasing stage to resample, and the
    particle layer of a primary pass that rasterized `particles` in its own sort (a splat
    scene's; None otherwise). depth_labels_only: buffers whose depth and labels are the
    frame's and whose colour is not (zeros where no interface wrote any): no shading, no shadow
    rays, and the interfaces' `interface_depth_labels`. subsamples: the anti-aliasing stage's
    sub-sample rays `dirs` (from cam's centre, laid out as `SubSamples` says) instead of cam's
    pixel rays; shaded by `shade_hits` (a splat's own primary view is of whole pixels)."""
    with _timed(timings, "rays"):
        if dirs is None:
            origin, dirs = cam.rays()
            dirs = dirs.reshape(-1, 3)
        else:
            origin = cam.origin.astype(np.float32)
        origins = np.broadcast_to(origin, dirs.shape)
    with _timed(timings, "primary"):
        hits = tracer.intersect(origin, dirs)
    front = part = None
    with _timed(timings, "shade"):
        if depth_labels_only and getattr(tracer.scene.appearance, "shade_primary", None) is None:
            # depth and labels of a mesh-shaded frame are its hits' own (and, where its rays miss
            # the mesh, the distance of what the appearance shows past it): nothing else to shade
            rgb, depth, labels = np.zeros((len(dirs), 3), np.float32), hits.t.copy(), tracer.labels_of(hits)
            if tracer.shows_past_mesh is not None and not hits.hit.all():
                tracer._misses(origins, dirs, np.flatnonzero(~hits.hit), depth)
        elif subsamples is not None:
            depth = hits.t.copy()
            rgb, labels = _shade_subsamples(tracer, origins, dirs, hits, t, depth), tracer.labels_of(hits)
        else:  # a splat's own primary view gives its depth and labels with its colour
            rgb, depth, labels, front, part = tracer.shade_primary(cam, origins, dirs, hits, particles=particles)
            if getattr(tracer.scene.appearance, "shade_primary", None) is not None:  # a mesh frame's hits are as seen
                hits = _seen_hits(tracer, hits, labels)
        labels = tracer.seen_labels(hits, labels, depth)  # "background" where a miss shows a field's shell
    h, w = (subsamples.k, len(subsamples.pixels) * subsamples.k) if subsamples is not None else (cam.height, cam.width)
    buf = FrameBuffers(
        h=h,
        w=w,
        origins=origins,
        dirs=dirs,
        hits=hits,
        rgb=rgb,
        depth=depth,
        labels=labels,
        media_dist=depth.copy(),  # its own array: an interface may edit it in place
        surface_rgb=rgb,
        front=front,
    )
    ctx = FrameContext(tracer=tracer, camera=cam, t=t, seed=seed, frame_index=frame_index,
                       camera_velocity=camera_velocity, subsamples=subsamples)
    requests = []
    for layer in tracer.layers:
        if _overrides(layer, "apply_interface"):
            with _timed(timings, f"interface:{layer.name}"):
                if depth_labels_only:
                    layer.interface_depth_labels(ctx, buf)
                else:
                    req = layer.apply_interface(ctx, buf)
                    if req is not None and subsamples is None:
                        requests.append(req)
    return buf, ctx, requests, part


def _seen_hits(tracer: Tracer, hits: Hits, labels: np.ndarray) -> Hits:
    """The primary hits as the frame shows them, for what follows (the interfaces: the flood's
    water, the rain's films; the screen cache). A hit whose pixel is labelled sky (a splat's
    fused mesh where the splat is transparent: `SplatAppearance.shade_primary` shows the sky
    there) is a miss: on the real capture the water stopped at the proxy's ragged silhouette
    around the splat's. An appearance with `surface_normals` (a splat: its proxy's smoothed
    normals) gives the normals the interfaces read (which way the rain's films face and
    mirror), not the proxy's voxel-scale facets. Called only for an appearance with its own
    primary view: a mesh frame's hits are what it shows."""
    surface = getattr(tracer.scene.appearance, "surface_normals", None)
    if surface is not None:
        hits = surface(hits)
    gone = hits.hit & (labels == LABELS["sky"])
    if not gone.any():
        return hits
    keep = ~gone
    return Hits(np.where(keep, hits.t, np.float32(np.inf)).astype(np.float32), np.where(keep, hits.face, -1),
                hits.bary, np.where(keep[:, None], hits.normal, 0).astype(np.float32),
                np.where(keep[:, None], hits.point, 0).astype(np.float32))


def _shade_subsamples(tracer: Tracer, origins: np.ndarray, dirs: np.ndarray, hits, t: float,
                      depth: np.ndarray) -> np.ndarray:
    """The sub-samples' scene radiance, shaded only where no layer's interface will replace it
    whole (`WeatherLayer.replaced_rays`: the water surface seen from the air); zeros there.
    depth (N,): the hits' distances, where rays miss the mesh the distance of what the
    appearance shows past it written in (a field scene's shell: such rays are always shaded,
    since only their shading says whether the water lies in front of it)."""
    replaced = None
    for layer in tracer.layers:
        r = layer.replaced_rays(origins, dirs, hits, t)
        if r is not None:
            replaced = r if replaced is None else replaced | r
    if replaced is not None and tracer.shows_past_mesh is not None:
        replaced &= hits.hit
    if replaced is None or not replaced.any():
        return tracer.shade_hits(origins, dirs, hits, depth=depth)
    return tracer.shade_hits(origins, dirs, hits, known=replaced, out=np.zeros((len(dirs), 3), np.float32), depth=depth)


def antialias(tracer: Tracer, cam: Camera, buf: FrameBuffers, requests: list[AARequest], fctx: dict) -> None:
    """The anti-aliasing stage (`render.antialias`): the pixels the interfaces asked for, each
    re-rendered from k x k sub-pixel rays through the frame's stages (scene hit, shading, every
    layer's interface, the camera segment's media) and averaged into the pixel: its colour and
    masks; its depth and label stay the pixel centre's. Media are applied here, so those
    pixels' media_dist becomes 0."""
    idx, k = requested_pixels(requests)
    m = len(idx)
    if m == 0:
        return
    rows, cols = np.divmod(idx, buf.w)
    off = subpixel_offsets(k)
    px = (cols[:, None] + off[None, :, 0]).reshape(-1)
    py = (rows[:, None] + off[None, :, 1]).reshape(-1)
    dirs = to_tiles(cam.pixel_dirs(px, py), m, k)
    sub, _, _, _ = _trace(tracer, cam, {}, subsamples=SubSamples(idx, k, buf), dirs=dirs, **fctx)
    rgb = tracer.attenuate(sub.rgb, sub.origins, sub.dirs, sub.media_dist) if tracer.media else sub.rgb
    buf.rgb[idx] = from_tiles(rgb, m, k).mean(axis=1)
    buf.media_dist[idx] = 0.0
    for name in sorted(set(buf.masks) | set(sub.masks)):
        buf.mask(name)[idx] = from_tiles(sub.mask(name), m, k).mean(axis=1)


def apply_media(tracer: Tracer, buf: FrameBuffers) -> None:
    """The camera segment's media over the frame: each pixel fogged at its media_dist; where the
    primary view left a translucent front layer (`FrameBuffers.front`: a splat's faint Gaussians
    over the sky) and nothing since changed the pixel (an interface, the AA stage), the
    background alone at media_dist and the layer over it at its own depth, fogged there
    (`Tracer.attenuate_over`)."""
    f = buf.front
    keep = None
    if f is not None:
        keep = (buf.media_dist[f.idx] == buf.depth[f.idx]) & (buf.labels[f.idx] == LABELS["sky"]) & (f.alpha < 1.0)
        if not keep.any():
            keep = None
    if keep is None:
        buf.rgb = tracer.attenuate(buf.rgb, buf.origins, buf.dirs, buf.media_dist)
        return
    idx, color, alpha, depth = f.idx[keep], f.color[keep], f.alpha[keep], f.depth[keep]
    rgb = np.array(buf.rgb, np.float32, copy=True)
    rgb[idx] = (rgb[idx] - color) / (1.0 - alpha)[:, None]  # the background behind the layer
    rgb = tracer.attenuate(rgb, buf.origins, buf.dirs, buf.media_dist)
    part = np.ascontiguousarray(rgb[idx])
    o = np.broadcast_to(buf.origins, buf.dirs.shape)[idx]
    tracer.attenuate_over(part, color, alpha, o, np.ascontiguousarray(buf.dirs[idx]), depth)
    rgb[idx] = part
    buf.rgb = rgb


def _overrides(layer: WeatherLayer, hook: str) -> bool:
    return getattr(type(layer), hook) is not getattr(WeatherLayer, hook)


def rasterize_splats(splats: ParticleSplats, camera: Camera, scene_depth: np.ndarray) -> ParticleLayer:
    """A weather's particle Gaussians as a layer in `camera`, depth-tested against scene_depth
    (H, W) ray distances (inf: sky) by the tile rasterizer (`raster.gaussians`, numba)."""
    from ..raster.gaussians import Gaussians, rasterize

    h, w = scene_depth.shape
    if len(splats) == 0:  # zero particles (or none in view): an empty layer
        z0 = np.zeros((h, w), np.float32)
        return ParticleLayer(np.zeros((h, w, 3), np.float32), z0, z0 + np.inf)
    g = Gaussians.from_numpy(splats.positions, splats.scales, splats.quats, splats.opacity, splats.color)
    img = rasterize(g, camera, scene_depth=scene_depth, backend="numba")
    return ParticleLayer(img.color.numpy(), img.alpha.numpy(), img.depth.numpy())


def composite_particles(tracer: Tracer, buf: FrameBuffers, part: ParticleLayer) -> None:
    """Over-composite a premultiplied particle layer; media fog it at its own depth, as a
    surface there (`Tracer.attenuate_over`: one pass, no un-premultiplied colour;
    `composite_particles_reference` gathers, un-premultiplies and re-premultiplies)."""
    alpha = part.alpha.reshape(-1).astype(np.float32)
    if not alpha.any():
        return
    tracer.attenuate_over(buf.rgb, part.color.reshape(-1, 3), alpha, buf.origins, buf.dirs, part.depth.reshape(-1))
    np.maximum(buf.mask("particles"), alpha, out=buf.mask("particles"))


def composite_particles_reference(tracer: Tracer, buf: FrameBuffers, part: ParticleLayer) -> None:
    """`composite_particles` with a medium, by its definition: attenuate the un-premultiplied
    colour at the particles' depth where there are particles, then re-premultiply."""
    color = part.color.reshape(-1, 3)
    alpha = part.alpha.reshape(-1).astype(np.float32)
    sel = np.flatnonzero(alpha > 0)
    a = alpha[sel, None]
    un = np.divide(color[sel], a, out=np.zeros_like(color[sel]), where=a > 0)
    un = tracer.attenuate(un, buf.origins[sel], buf.dirs[sel], part.depth.reshape(-1)[sel])
    c = un * a
    buf.rgb[sel] = buf.rgb[sel] * (1.0 - alpha[sel, None]) + c
    buf.mask("particles")[sel] = np.maximum(buf.mask("particles")[sel], alpha[sel])


def resolve(buf: FrameBuffers, s: int, *, timings: dict, index: int, t: float,
            centre: FrameBuffers | None = None) -> Frame:
    """Box-filter the supersampled buffers down by s; depth and labels of the pixel centre: from
    `centre` (the centre rays' own buffers, needed for even s) or the middle sub-sample (odd s)."""
    h, w = buf.h // s, buf.w // s
    rgb = buf.rgb.reshape(buf.h, buf.w, 3)
    depth = buf.depth.reshape(buf.h, buf.w)
    labels = buf.labels.reshape(buf.h, buf.w)
    masks = {k: v.reshape(buf.h, buf.w) for k, v in buf.masks.items()}
    if s > 1:
        rgb = rgb.reshape(h, s, w, s, 3).mean(axis=(1, 3))
        if centre is not None:
            depth = centre.depth.reshape(h, w)
            labels = centre.labels.reshape(h, w)
        elif s % 2 == 1:
            c = s // 2  # sub-sample (s - 1) / 2 of each pixel is its centre for odd s
            depth = depth[c::s, c::s]
            labels = labels[c::s, c::s]
        else:
            raise ValueError(f"resolve: supersample {s} is even; the centre rays' buffers are needed")
        masks = {k: v.reshape(h, s, w, s).mean(axis=(1, 3)) for k, v in masks.items()}
    return Frame(
        rgb=np.ascontiguousarray(rgb, dtype=np.float32),
        depth=np.ascontiguousarray(depth, dtype=np.float32),
        labels=np.ascontiguousarray(labels, dtype=np.uint8),
        masks={k: np.ascontiguousarray(v, dtype=np.float32) for k, v in masks.items()},
        timings=timings,
        index=index,
        t=t,
    )
