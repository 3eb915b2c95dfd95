"""Atomic output files (``gaussians.core.atomic``): write to a temporary file in the same folder, then rename."""

from __future__ import annotations

import os

from gaussians.core.atomic import atomic_open, atomic_path

__all__ = ["atomic_open", "atomic_path", "write_atomic"]


def write_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)
