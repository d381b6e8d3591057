"""Atomic file writes: a temporary file in the same folder, fsync'd, then renamed over."""
from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np


def _read_umask() -> int:
    """The process's umask, without changing it (os.umask can only be read by setting it, which
    races with threads): Linux states it in /proc/self/status; elsewhere set-and-restore once."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


FILE_MODE = 0o666 & ~_read_umask()
"""Mode of every file geoweather writes: what open() would give (mkstemp's own is 0600)."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), FILE_MODE)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        # Never leave a half-written file behind, whatever interrupted us (KeyboardInterrupt too).
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def npy_bytes(array: np.ndarray) -> bytes:
    """`array` as the bytes of a .npy file."""
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def png_bytes(image: np.ndarray, *, where: str = "PNG") -> bytes:
    """image: (H, W) or (H, W, 3) uint8 (RGB) or uint16 -> the bytes of a PNG file."""
    import cv2

    img = image[..., ::-1] if image.ndim == 3 else image  # OpenCV wants BGR
    ok, enc = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise OSError(f"{where}: PNG encoding failed")
    return enc.tobytes()


def atomic_save_npy(path: Path, array: np.ndarray) -> None:
    atomic_write_bytes(path, npy_bytes(array))


def atomic_save_png(path: Path, image: np.ndarray) -> None:
    """image: (H, W) or (H, W, 3) uint8 (RGB) or uint16."""
    atomic_write_bytes(path, png_bytes(image, where=str(path)))
