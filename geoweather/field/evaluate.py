"""Held-out PSNR of a field on a fixed random subset of the held-out views' pixels.

Rendering every held-out pixel at every evaluation took 4-6 minutes a time on a real capture
(8 views of 1080 x 1920). The mean squared error over n pixels drawn uniformly from all of them is
an unbiased estimate of the whole views' (its standard error falls as 1 / sqrt(n)); drawing them
once, with the run's seed, makes every evaluation of a run score the same pixels, so the PSNR
curve against time compares like with like. `psnr` renders them in chunks with an optional
progress bar.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..conventions import linear_to_srgb
from .pipeline import FieldBundle, render_rays


@dataclass(frozen=True)
class HeldoutRays:
    """N held-out pixels as rays, with the sRGB colour the image has there."""

    origins: torch.Tensor  # (N, 3) float32
    dirs: torch.Tensor  # (N, 3) float32 unit
    target_srgb: np.ndarray  # (N, 3) float64 in [0, 1]

    def __len__(self) -> int:
        return len(self.target_srgb)

    def head(self, n: int) -> "HeldoutRays":
        """The first n rays (the subset is in random order: still a uniform draw)."""
        return HeldoutRays(self.origins[:n], self.dirs[:n], self.target_srgb[:n])


def image_srgb(image: np.ndarray) -> np.ndarray:
    """An image as a dataset holds it -> (H, W, 3) float64 sRGB in [0, 1]: 8- and 16-bit codes are
    sRGB already (/ 255, / 65535), float images are linear RGB (encoded)."""
    if image.dtype in (np.uint8, np.uint16):
        return image.astype(np.float64) / float(np.iinfo(image.dtype).max)
    return linear_to_srgb(np.asarray(image, np.float32)).astype(np.float64)


def heldout_rays(cameras, images, n: int, *, seed: int = 0, keep=None) -> HeldoutRays:
    """n pixels drawn without replacement from all pixels of `cameras`' `images` (all of them when
    there are fewer), in random order. keep: per view None or (H, W) bool, the pixels that show
    the scene (a mask's, not an RGBA image's transparent ones: no colour to score); None: all."""
    keep = [None] * len(cameras) if keep is None else list(keep)
    flat = [np.arange(c.width * c.height) if k is None else np.flatnonzero(np.asarray(k).reshape(-1))
            for c, k in zip(cameras, keep)]
    sizes = [len(f) for f in flat]
    total = int(sum(sizes))
    rng = np.random.default_rng(seed)
    pick = rng.permutation(total)[: min(int(n), total)] if total else np.zeros(0, np.int64)
    starts = np.cumsum([0] + sizes)
    view = np.searchsorted(starts, pick, side="right") - 1
    o = np.zeros((len(pick), 3), np.float32)
    d = np.zeros((len(pick), 3), np.float32)
    t = np.zeros((len(pick), 3), np.float64)
    for v, (cam, img) in enumerate(zip(cameras, images)):
        sel = np.flatnonzero(view == v)
        if len(sel) == 0:
            continue
        local = flat[v][pick[sel] - starts[v]]
        origin, dirs = cam.rays()
        o[sel] = origin
        d[sel] = dirs.reshape(-1, 3)[local]
        t[sel] = image_srgb(img).reshape(-1, 3)[local]
    return HeldoutRays(torch.from_numpy(o), torch.from_numpy(d), t)


def psnr(bundle: FieldBundle, rays: HeldoutRays, **kw) -> float:
    """PSNR (dB) of the field on `rays` (`score`'s first value)."""
    return score(bundle, rays, **kw)[0]


@torch.no_grad()
def score(bundle: FieldBundle, rays: HeldoutRays, *, chunk: int = 8192, chunk_samples: int = 1 << 18, progress=None,
          max_seconds: float | None = None) -> tuple[float, int]:
    """PSNR (dB) of the field's sRGB render against the targets (mean image embedding), and how
    many of the rays it was measured on (NaN, 0 without rays).

    progress: an optional tqdm-like bar advanced by the rays rendered. max_seconds: stop after the
    chunk that passes this time (the first chunk always renders); the rays are in random order, so
    the ones rendered are still a uniform draw. A trained field can render 1000x slower than the
    nearly empty one whose speed sized the evaluation: this is what bounds it. A chunk holds at
    most `chunk` rays and `chunk_samples` marched samples (the leading rays that fit,
    `render.rays_within_budget`), so that the time is checked often on a full occupancy grid too:
    the fox's one chunk of 8192 rays at 1024 samples each took 5 minutes loaded."""

    def squared_error(r, s: int) -> float:
        got = linear_to_srgb(r.rgb.cpu().numpy()).astype(np.float64)
        return float(((got - rays.target_srgb[s : s + len(got)]) ** 2).sum())

    se, n = over_chunks(bundle, rays, squared_error, chunk=chunk, chunk_samples=chunk_samples, progress=progress,
                        max_seconds=max_seconds)
    return (float("nan"), 0) if n == 0 else (-10.0 * math.log10(max(se / (3 * n), 1e-20)), n)


@torch.no_grad()
def empty_opacity(bundle: FieldBundle, rays: HeldoutRays, *, chunk: int = 8192, chunk_samples: int = 1 << 18,
                  max_seconds: float | None = None) -> tuple[float, int]:
    """Mean 1 - T (box and outer shell, `RayRender.total_opacity`) over held-out rays the dataset
    says are empty (an RGBA image's transparent pixels): the fog a field leaves in front of the
    background, 0 when they are clear; NaN without such rays (`train` then draws none and logs
    none). And how many rays it was measured on.

    chunk, chunk_samples, max_seconds: as in `score` (the same chunks, `over_chunks`), so that it
    is bounded like the PSNR it is logged with."""
    total, n = over_chunks(bundle, rays, lambda r, s: float(r.total_opacity.sum()), chunk=chunk,
                           chunk_samples=chunk_samples, max_seconds=max_seconds)
    return (float("nan"), 0) if n == 0 else (total / n, n)


@torch.no_grad()
def over_chunks(bundle: FieldBundle, rays: HeldoutRays, measure, *, chunk: int = 8192, chunk_samples: int = 1 << 18,
                progress=None, max_seconds: float | None = None) -> tuple[float, int]:
    """The sum of measure(render, first) over the chunks `rays` are rendered in (`render_rays`
    of at most `chunk` rays and `chunk_samples` marched samples; `first`: the chunk's first ray's
    index in `rays`), and how many rays were rendered: all of them, or up to the chunk that
    passes `max_seconds` (the first chunk always renders). The field renders in eval mode (no
    occupancy observations from evaluation renders) and is put back as it was."""
    import time

    dev = bundle.aabb.device
    was_training = bundle.field.training
    bundle.field.eval()
    total, n = 0.0, 0
    t0 = time.perf_counter()
    try:
        while n < len(rays):
            r = render_rays(bundle, rays.origins[n : n + chunk].to(dev), rays.dirs[n : n + chunk].to(dev),
                            sample_budget=chunk_samples)
            total += measure(r, n)
            got = len(r.opacity)
            n += got
            if progress is not None:
                progress.update(got)
            if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
                break
    finally:
        bundle.field.train(was_training)
    return total, n


__all__ = ["HeldoutRays", "empty_opacity", "heldout_rays", "image_srgb", "over_chunks", "psnr", "score"]
