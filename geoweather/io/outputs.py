"""The run folder: frames, depth, labels, masks, video and manifest, written atomically.

A run folder says it is one: `.geoweather-run` is the first file written into it. A run folder
is complete when `manifest.json` exists (written last). While rendering it holds
`progress.json` with a fingerprint of the config, so an interrupted run resumes (`resume=True`)
with only the missing frames, and a different config is never mixed into it; and the renderer
holds an exclusive lock on `.geoweather-run.lock` (fcntl), so a second run (an `--overwrite`
among them) cannot write into a folder that is being rendered. `overwrite` deletes only files
geoweather makes, by name (`frames/00000.png`, `depth/00000.npy`, `video.mp4`, ...); a file of
the user's in the folder survives it, and a folder that is not a run folder is never written into.
"""
from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import re
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import ConfigError, format_bytes
from ..conventions import LABEL_COLORS, to_uint8_srgb
from .atomic import atomic_write_bytes, atomic_write_text, npy_bytes, png_bytes

MARKER = ".geoweather-run"
"""First file of every run folder: {"geoweather": "run"}. Its absence makes a folder foreign."""
LOCK = ".geoweather-run.lock"
"""Held (fcntl.flock, exclusive) by the one process writing the run; it holds that process's pid."""
MANIFEST = "manifest.json"
PROGRESS = "progress.json"
VIDEO = "video.mp4"
VIDEO_TMP = ".video.mp4.partial.mp4"
_OWN_TOP = {MARKER, LOCK, MANIFEST, PROGRESS, VIDEO}
_FRAME_DIRS = {"frames": ".png", "depth": ".npy", "labels": ".png", "labels_color": ".png"}
_MASK_DIR = "masks"
_NUMBERED = re.compile(r"^\d{5,}\.(png|npy)$")
_TEMP = re.compile(r"^\.(\d{5,}\.(png|npy)|" + "|".join(re.escape(n) for n in (MARKER, LOCK, MANIFEST, PROGRESS, VIDEO))
                   + r")\.[^/]+\.partial$|^" + re.escape(VIDEO_TMP) + "$")
"""Temporary files of geoweather's own atomic writes (`.NAME.XXXX.partial`, NAME one of its files)
and of the video encoder; a user's `.notes.partial` is not one (it is never deleted)."""
_VIRTUAL_ROOTS = ("/proc", "/sys", "/dev")


def fingerprint(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


# --- what geoweather owns in a folder -------------------------------------------------------------
def _own_files(path: Path) -> tuple[list[Path], list[Path], list[Path]]:
    """(geoweather's files, its temporary files, foreign entries) of the run folder `path`;
    the marker and lock are not listed (they outlive an overwrite)."""
    own: list[Path] = []
    temps: list[Path] = []
    foreign: list[Path] = []

    def numbered_dir(d: Path, ext: str | None) -> None:
        for q in d.iterdir():
            if q.is_file() and _TEMP.match(q.name):
                temps.append(q)
            elif q.is_file() and _NUMBERED.match(q.name) and (ext is None or q.suffix == ext):
                own.append(q)
            else:
                foreign.append(q)

    for q in path.iterdir():
        if q.name in (MARKER, LOCK):
            continue
        if q.is_file() and q.name in _OWN_TOP:
            own.append(q)
        elif q.is_file() and _TEMP.match(q.name):
            temps.append(q)
        elif q.is_dir() and not q.is_symlink() and q.name in _FRAME_DIRS:
            numbered_dir(q, _FRAME_DIRS[q.name])
        elif q.is_dir() and not q.is_symlink() and q.name == _MASK_DIR:
            for m in q.iterdir():
                if m.is_dir() and not m.is_symlink():
                    numbered_dir(m, ".png")
                else:
                    foreign.append(m)
        else:
            foreign.append(q)
    return own, temps, foreign


def _read_json(p: Path) -> Any:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def is_run_folder(path: str | Path) -> bool:
    """Whether `path` is a geoweather run folder: it carries the marker, or (a run written
    before the marker existed) holds nothing but a run's files with a run's progress/manifest."""
    path = Path(path)
    if (path / MARKER).is_file():
        return isinstance(_read_json(path / MARKER), dict) and _read_json(path / MARKER).get("geoweather") == "run"
    try:
        own, temps, foreign = _own_files(path)
    except OSError:
        return False
    if foreign:
        return False
    if not own and temps and all(q.name.startswith(f".{MARKER}.") for q in temps):
        return True  # killed while writing its marker (the marker's temporary file is all there is)
    progress = _read_json(path / PROGRESS) if (path / PROGRESS).is_file() else None
    manifest = _read_json(path / MANIFEST) if (path / MANIFEST).is_file() else None
    return (isinstance(progress, dict) and "fingerprint" in progress) or \
        (isinstance(manifest, dict) and "config" in manifest and "versions" in manifest)


def check_output_location(path: str | Path, *, need_bytes: int = 0) -> None:
    """Before any work: `path` can become (or already is) a run folder, on a real, writable
    file system with room for `need_bytes`; else one ConfigError naming the path and why."""
    path = Path(path)
    check_writable_location(path, need_bytes=need_bytes)
    if path.is_dir():
        try:
            entries = any(path.iterdir())
        except OSError as e:
            raise ConfigError(f"{path}: cannot read the folder ({e.strerror or e})") from None
        if entries and not is_run_folder(path):
            raise ConfigError(f"{path}: exists and is not a geoweather run folder (no {MARKER}); refusing to write into it")
        _probe_lock(path)


def _probe_lock(path: Path) -> None:
    """Fail fast, before the scene loads, when another process holds the run's lock (a racing
    --overwrite waited for its whole scene load to be refused). RunFolder takes the lock itself."""
    import fcntl

    try:
        fd = os.open(path / LOCK, os.O_RDONLY)
    except OSError:
        return  # no lock file: no writer (or unreadable: RunFolder says so)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        other = os.read(fd, 32).decode(errors="replace").strip() or "?"
        raise ConfigError(f"{path}: another geoweather process (pid {other}) is writing this run; "
                          "wait for it or use another folder") from None
    except OSError:
        pass
    finally:
        os.close(fd)  # closing releases the probe's shared lock


def check_writable_location(path: str | Path, *, need_bytes: int = 0) -> None:
    """`path` (a folder to be, or one that is) lies on a real, writable file system, under
    folders and not files, with `need_bytes` free; else one ConfigError naming it and why."""
    path = Path(path)
    absolute = Path(os.path.abspath(path))
    real = Path(os.path.realpath(absolute))
    for root in _VIRTUAL_ROOTS:
        if real == Path(root) or Path(root) in real.parents:
            raise ConfigError(f"{path}: under {root}, a virtual file system; give a folder on a disk")
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{path}: exists and is not a folder")
    anc = absolute
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(f"{path}: {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ConfigError(f"{path}: {anc} is not writable")
    try:
        st = os.statvfs(anc)
    except OSError:
        return
    if st.f_flag & getattr(os, "ST_RDONLY", 1):
        raise ConfigError(f"{path}: {anc} is on a read-only file system")
    free = st.f_bavail * st.f_frsize
    if need_bytes > free:
        raise ConfigError(f"{path}: needs up to ~{format_bytes(need_bytes)}, and its disk has "
                          f"{format_bytes(free)} free; free space or write less")


def _os_error(path: Path, e: OSError) -> ConfigError:
    return ConfigError(f"{path}: {e.strerror or e}" + (" (disk full)" if e.errno == errno.ENOSPC else ""))


class RunFolder:
    """Owns one output folder for the length of a run (holding its lock until `close`)."""

    def __init__(self, path: str | Path, config: dict[str, Any], *, overwrite: bool = False, resume: bool = False,
                 identity: Callable[[dict[str, Any]], dict[str, Any]] | None = None):
        """identity: the part of a config that names its run (default: all of it); the api leaves
        out weather fields at their defaults, so a run started before a config gained a field
        resumes. A fingerprint of the whole config (what runs wrote before) is accepted too."""
        self.path = Path(path)
        self.config = config
        self._identity = identity or (lambda c: c)
        self.fp = fingerprint(self._identity(config))
        self.complete = False
        """True when `resume` found this very run finished: there is nothing to render or write."""
        self._lock_fd: int | None = None
        check_output_location(self.path)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            if not (self.path / MARKER).is_file():
                atomic_write_text(self.path / MARKER, json.dumps({"geoweather": "run", "format": 1}) + "\n")
            self._lock()
        except OSError as e:
            self.close()
            raise _os_error(self.path, e) from None
        try:
            self._claim(overwrite=overwrite, resume=resume)
        except BaseException:
            self.close()
            raise

    def _lock(self) -> None:
        import fcntl

        fd = os.open(self.path / LOCK, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise ConfigError(f"{self.path}: another geoweather process (pid {other}) is writing this run; "
                              "wait for it or use another folder") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def _claim(self, *, overwrite: bool, resume: bool) -> None:
        """Under the lock: drop what killed writers left half-done, then start, resume or replace."""
        try:
            for d in (*_FRAME_DIRS, _MASK_DIR):  # a frames/ that links to the user's photos: writes went there
                if (self.path / d).is_symlink():
                    raise ConfigError(f"{self.path / d}: is a link (to {os.path.realpath(self.path / d)}); "
                                      "geoweather writes only into folders of its own")
            own, temps, _ = _own_files(self.path)
            for q in temps:  # no one else writes here: these are from a killed process
                q.unlink(missing_ok=True)
            complete = (self.path / MANIFEST).is_file()
            has_progress = (self.path / PROGRESS).is_file()
            if overwrite:
                self._delete_own(own)
            elif complete and resume and self._finished_with_this_config():
                self.complete = True  # resume is idempotent: a kill after the last write left nothing to do
                return
            elif complete:
                other = " with another config" if resume else ""
                raise ConfigError(f"{self.path}: a finished run{other} exists (use --overwrite to replace it)")
            elif has_progress:
                if not resume:
                    raise ConfigError(f"{self.path}: an unfinished run exists (use --resume to continue it or --overwrite)")
                if not self._same_run(_read_json(self.path / PROGRESS)):
                    raise ConfigError(f"{self.path}: the unfinished run used another config; use --overwrite")
            elif own and not resume:
                raise ConfigError(f"{self.path}: holds frames of an unknown run (use --overwrite to replace them)")
            elif own:
                raise ConfigError(f"{self.path}: holds frames but no progress.json; its config is unknown, use --overwrite")
            atomic_write_text(self.path / PROGRESS, json.dumps(strict_json({"fingerprint": self.fp, "config": self.config}), indent=1, default=str))
        except OSError as e:
            raise _os_error(self.path, e) from None

    def _same_run(self, progress: Any) -> bool:
        """Whether progress.json names this run: by the config it stores (seen through `identity`),
        else by its fingerprint (of the whole config, or of its identity)."""
        if not isinstance(progress, dict):
            return False
        if isinstance(progress.get("config"), dict):
            return fingerprint(self._identity(progress["config"])) == self.fp
        return progress.get("fingerprint") in (self.fp, fingerprint(self.config))

    def _finished_with_this_config(self) -> bool:
        manifest = _read_json(self.path / MANIFEST)
        if not isinstance(manifest, dict) or not isinstance(manifest.get("config"), dict):
            return False
        return fingerprint(self._identity(manifest["config"])) == self.fp

    def _delete_own(self, own: list[Path]) -> None:
        """Delete geoweather's own files (by name) and the folders they leave empty; nothing else."""
        (self.path / MANIFEST).unlink(missing_ok=True)  # first: a half-deleted run is never "finished"
        for q in own:
            q.unlink(missing_ok=True)
        dirs = [self.path / d for d in _FRAME_DIRS] + [self.path / _MASK_DIR]
        masks = self.path / _MASK_DIR
        if masks.is_dir():
            dirs = [m for m in masks.iterdir() if m.is_dir()] + dirs
        for d in dirs:
            try:
                d.rmdir()  # only when empty: a user's file inside keeps its folder
            except OSError:
                pass

    def close(self) -> None:
        """Release the lock (the process's exit releases it too, even under kill -9)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    # --- per frame ----------------------------------------------------------------------------
    def frame_path(self, i: int) -> Path:
        return self.path / "frames" / f"{i:05d}.png"

    def has_frame(self, i: int) -> bool:
        """A frame counts once all its files exist (each written atomically; the PNG last)."""
        return self.frame_path(i).exists() and (self.path / "depth" / f"{i:05d}.npy").exists()

    def write_frame(self, i: int, frame) -> None:
        """frame: a `Frame` (rgb, depth, labels, masks); io does not import render."""
        write_frame_files(self.path, encode_frame(i, frame))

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

        out = self.path / VIDEO
        tmp = self.path / VIDEO_TMP  # a kill leaves it; the next RunFolder on this folder removes it
        first = self.read_frame_image(0)
        h, w = first.shape[:2]
        # H.264 in yuv420p needs even sizes: pad by one pixel where needed rather than resample.
        ph, pw = h % 2, w % 2
        try:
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
        except (OSError, RuntimeError, ValueError) as e:
            # The encoder fails as ffmpeg does (a broken pipe, a RuntimeError): frames are intact,
            # so the run resumes; say where and why in one line.
            tmp.unlink(missing_ok=True)
            if isinstance(e, ConfigError):
                raise
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e).strip().splitlines()[-1][:200] if str(e).strip() else type(e).__name__
            raise OSError(getattr(e, "errno", None) or errno.EIO, f"video encoding failed ({why})", str(out)) from None
        return out

    def finish(self, manifest: dict[str, Any]) -> None:
        atomic_write_text(self.path / MANIFEST, json.dumps(strict_json(manifest), indent=1, default=_json_default, allow_nan=False))
        (self.path / PROGRESS).unlink(missing_ok=True)


# --- one frame's files, apart from the folder's lock: workers write them (distribute/) ---------------
def encode_frame(i: int, frame) -> list[tuple[str, bytes]]:
    """Frame i's files as (path relative to the run folder, bytes), in the order they are to be
    written: depth, labels, masks, and the frame's PNG last (`RunFolder.has_frame` looks for it).
    frame: a `Frame` (rgb, depth, labels, masks). Encoding is deterministic: the same frame
    encodes to the same bytes in any process."""
    name = f"{i:05d}"
    files = [(f"depth/{name}.npy", npy_bytes(frame.depth)), (f"labels/{name}.png", png_bytes(frame.labels))]
    for k, m in frame.masks.items():
        files.append((f"masks/{k}/{name}.png", png_bytes((np.clip(m, 0, 1) * 255 + 0.5).astype(np.uint8))))
    files.append((f"frames/{name}.png", png_bytes(to_uint8_srgb(frame.rgb))))
    return files


def write_frame_files(root: str | Path, files: list[tuple[str, bytes]]) -> None:
    """Write `encode_frame`'s files under the run folder `root`, each atomically, in order.

    Any process may call it for a folder whose `RunFolder` another process holds (a worker
    writing for its driver): every file is whole or absent, and a frame counts once its PNG,
    written last, exists, so a worker killed mid-frame leaves that frame missing, never torn.
    Its temporary files are removed by the next `RunFolder` on the folder."""
    root = Path(root)
    for rel, data in files:
        atomic_write_bytes(root / rel, data)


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
