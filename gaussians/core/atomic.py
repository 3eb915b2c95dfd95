"""Atomic output files: write a temporary file in the target's folder, then rename it onto the target,
so a reader never sees a half-written file and a failed write leaves the old one (or none).

The temporary file gets the permissions a plain ``open(path, "w")`` would give (``0o666`` less the umask),
not ``mkstemp``'s owner-only ``0o600``, so the outputs are readable by whoever may read the folder.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["temporary_sibling", "atomic_path", "atomic_open"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temporary_sibling(path: str | os.PathLike, suffix: str = ".tmp") -> Path:
    """Create an empty, uniquely named hidden file next to ``path`` (its folder created if missing) with
    the permissions of a plainly opened file; the caller renames it onto ``path`` (``os.replace``) or removes it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    return Path(tmp)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp"):
    """Yield a temporary path next to ``path`` for a writer that takes a file name (an image or npz
    library); on success it replaces ``path``, on error it is removed. ``suffix`` lets the writer infer the format."""
    tmp = temporary_sibling(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w"):
    """Open a temporary file next to ``path``; on success it is flushed to disk (fsync) and replaces
    ``path``, on error it is removed."""
    with atomic_path(path) as tmp:
        with open(tmp, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
