"""Atomic output files (``gaussians.core.atomic``): write to a temporary file in the same folder, then rename."""

from __future__ import annotations

import json
import math
import os

from gaussians.core.atomic import atomic_open, atomic_path

__all__ = ["atomic_open", "atomic_path", "write_atomic", "csv_cell"]


def write_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)


def csv_cell(v):
    """A value as a CSV cell: floats round-trip (``repr``; NaN as ``nan``), lists and dicts as JSON, None empty."""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return "" if v is None else v
