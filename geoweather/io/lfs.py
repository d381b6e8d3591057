"""Git LFS pointers: the ~130-byte text file a clone without `git lfs` leaves where a large file
(an image, a mesh, a splat, a COLMAP model) should be. Every reader refuses one by name, with the
fix, instead of 'not a ply file' or 'unreadable image'."""
from __future__ import annotations

from pathlib import Path

from ..config import ConfigError

LFS_MAGIC = b"version https://git-lfs.github.com/spec/"
MAX_POINTER_BYTES = 1024
"""The spec's pointers are under 200 bytes; anything larger is not one."""


def is_lfs_pointer_bytes(data: bytes | memoryview) -> bool:
    """Whether bytes already read are a pointer (what `is_lfs_pointer` tests, without a second read)."""
    return len(data) <= MAX_POINTER_BYTES and bytes(data[: len(LFS_MAGIC)]) == LFS_MAGIC


def is_lfs_pointer(path: str | Path) -> bool:
    try:
        p = Path(path)
        if not p.is_file() or p.stat().st_size > MAX_POINTER_BYTES:
            return False
        with open(p, "rb") as f:
            return f.read(len(LFS_MAGIC)) == LFS_MAGIC
    except OSError:
        return False


def check_not_lfs_pointer(path: str | Path, what: str = "file", *, data: bytes | memoryview | None = None) -> None:
    """ConfigError naming `path` when it is a Git LFS pointer rather than the `what` itself;
    `data`: the file's bytes where the caller has read them already (no second read)."""
    if is_lfs_pointer(path) if data is None else is_lfs_pointer_bytes(data):
        raise ConfigError(f"{path}: a Git LFS pointer, not the {what} itself (the repository was cloned without "
                          "its LFS files); run `git lfs pull` in that repository, or get the file another way")
