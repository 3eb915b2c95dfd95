"""Array arguments of the render entry points: NumPy-like (uploaded) or Warp arrays used in place."""

from __future__ import annotations

import numpy as np
import warp as wp

TAILS = {wp.vec3: (3,), wp.mat33: (3, 3), wp.float32: ()}
SHAPE_TEXT = {wp.vec3: "(N, 3)", wp.mat33: "(N, 3, 3)", wp.float32: "(N,)"}


def resolve_device(device, arrays) -> wp.context.Device:
    """``device`` if given, else the device of the first Warp array in ``arrays``, else Warp's preferred one."""
    if device is not None:
        return wp.get_device(device)
    for a in arrays:
        if isinstance(a, wp.array):
            return a.device
    return wp.get_preferred_device()


def to_warp(name: str, value, dtype, n: int | None, device) -> wp.array:
    """``value`` as a 1-D Warp array of ``dtype`` on ``device``; no copy for matching Warp arrays."""
    tail = TAILS[dtype]
    expected = SHAPE_TEXT[dtype] + ("" if n is None else f" with N = {n} (as means)")
    if isinstance(value, wp.array):
        if value.device != device:
            raise ValueError(f"{name} is on device {value.device}, expected {device}")
        if value.dtype == dtype and value.ndim == 1:
            array = value
        elif value.dtype == wp.float32 and value.ndim == 1 + len(tail) and tuple(value.shape[1:]) == tail:
            if not value.is_contiguous:
                raise ValueError(f"{name} must be a contiguous Warp array")
            array = value.view(dtype) if tail else value
        else:
            raise ValueError(
                f"{name} must be a Warp array of {dtype.__name__} (shape (N,)) or float32 of shape "
                f"{SHAPE_TEXT[dtype]}, got dtype {value.dtype.__name__} with shape {value.shape}"
            )
        if n is not None and array.shape[0] != n:
            raise ValueError(f"{name} must have shape {expected}, got {array.shape[0]} elements")
        return array
    host = np.asarray(value, dtype=np.float32)
    if host.ndim != 1 + len(tail) or tuple(host.shape[1:]) != tail or (n is not None and host.shape[0] != n):
        raise ValueError(f"{name} must have shape {expected}, got {host.shape}")
    return wp.array(np.ascontiguousarray(host), dtype=dtype, device=device)
