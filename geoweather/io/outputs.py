"""The run folder: frames, depth, labels, masks, video and manifest, written atomically.

A run folder is complete when `manifest.json` exists (written last). While rendering it holds
`progress.json` with a fingerprint of the config, so an interrupted run resumes (`resume=True`)
with only the missing frames, and a different config is never mixed into it. An existing run is
never overwritten unless asked; a folder that is not a geoweather run is never deleted.
"""
from __future__ import annotations

import hashlib
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError
from ..conventions import LABEL_COLORS, to_uint8_srgb
from .atomic import atomic_save_npy, atomic_save_png, atomic_write_text

MANIFEST = "manifest.json"
PROGRESS = "progress.json"
_RUN_ENTRIES = {"frames", "depth", "labels", "masks", "video.mp4", MANIFEST, PROGRESS, "labels_color"}


def fingerprint(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


class RunFolder:
    """Owns one output folder for the length of a run."""

    def __init__(self, path: str | Path, config: dict[str, Any], *, overwrite: bool = False, resume: bool = False):
        self.path = Path(path)
        self.config = config
        self.fp = fingerprint(config)
        if self.path.exists():
            if not self.path.is_dir():
                raise ConfigError(f"{self.path}: exists and is not a folder")
            entries = {p.name for p in self.path.iterdir()}
            if entries and not entries <= _RUN_ENTRIES:
                raise ConfigError(f"{self.path}: exists and is not a geoweather run folder; refusing to write into it")
            complete = MANIFEST in entries
            if overwrite:
                shutil.rmtree(self.path)
            elif complete:
                raise ConfigError(f"{self.path}: a finished run exists (use --overwrite to replace it)")
            elif PROGRESS in entries:
                old = json.loads((self.path / PROGRESS).read_text()).get("fingerprint")
                if not resume:
                    raise ConfigError(f"{self.path}: an unfinished run exists (use --resume to continue it or --overwrite)")
                if old != self.fp:
                    raise ConfigError(f"{self.path}: the unfinished run used another config; use --overwrite")
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.path / PROGRESS, json.dumps(strict_json({"fingerprint": self.fp, "config": config}), indent=1, default=str))

    # --- per frame ----------------------------------------------------------------------------
    def frame_path(self, i: int) -> Path:
        return self.path / "frames" / f"{i:05d}.png"

    def has_frame(self, i: int) -> bool:
        """A frame counts once all its files exist (each written atomically; the PNG last)."""
        return self.frame_path(i).exists() and (self.path / "depth" / f"{i:05d}.npy").exists()

    def write_frame(self, i: int, frame) -> None:
        """frame: a `Frame` (rgb, depth, labels, masks); io does not import render."""
        name = f"{i:05d}"
        atomic_save_npy(self.path / "depth" / f"{name}.npy", frame.depth)
        atomic_save_png(self.path / "labels" / f"{name}.png", frame.labels)
        for k, m in frame.masks.items():
            atomic_save_png(self.path / "masks" / k / f"{name}.png", (np.clip(m, 0, 1) * 255 + 0.5).astype(np.uint8))
        atomic_save_png(self.frame_path(i), to_uint8_srgb(frame.rgb))

    def read_frame_image(self, i: int) -> np.ndarray:
        import cv2

        img = cv2.imread(str(self.frame_path(i)), cv2.IMREAD_COLOR)
        if img is None:
            raise ConfigError(f"{self.frame_path(i)}: unreadable frame")
        return img[..., ::-1]

    # --- end of run -----------------------------------------------------------------------------
    def write_video(self, n: int, fps: float) -> Path | None:
        """Encode frames 0..n-1 into video.mp4 (H.264 through imageio-ffmpeg), atomically."""
        if n == 0:
            return None
        import imageio.v2 as imageio

        out = self.path / "video.mp4"
        tmp = self.path / ".video.mp4.partial.mp4"
        first = self.read_frame_image(0)
        h, w = first.shape[:2]
        # H.264 in yuv420p needs even sizes: pad by one pixel where needed rather than resample.
        ph, pw = h % 2, w % 2
        writer = imageio.get_writer(
            tmp, fps=fps, codec="libx264", quality=8, macro_block_size=1,
            pixelformat="yuv420p", ffmpeg_log_level="error",
        )
        try:
            for i in range(n):
                img = first if i == 0 else self.read_frame_image(i)
                if ph or pw:
                    img = np.pad(img, ((0, ph), (0, pw), (0, 0)), mode="edge")
                writer.append_data(img)
        finally:
            writer.close()
        tmp.replace(out)
        return out

    def finish(self, manifest: dict[str, Any]) -> None:
        atomic_write_text(self.path / MANIFEST, json.dumps(strict_json(manifest), indent=1, default=_json_default, allow_nan=False))
        (self.path / PROGRESS).unlink(missing_ok=True)


def strict_json(o: Any) -> Any:
    """Non-finite floats as the strings "inf", "-inf", "nan": manifest.json stays standard JSON
    (json.dumps would write the non-standard Infinity / NaN tokens)."""
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    if isinstance(o, dict):
        return {k: strict_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [strict_json(v) for v in o]
    if isinstance(o, np.ndarray):
        return strict_json(o.tolist())
    if isinstance(o, (np.floating, np.integer)):
        return strict_json(o.item())
    return o


def _json_default(o: Any):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


def label_preview(labels: np.ndarray) -> np.ndarray:
    """(H, W) class ids -> (H, W, 3) uint8 colours for looking at."""
    return LABEL_COLORS[np.minimum(labels, len(LABEL_COLORS) - 1)]
