"""A checkerboard ground plane made of flat Gaussians, and concatenation of Gaussian sets for rendering.

The plane is y = ``height_m`` (world y-up). Gaussians sit on a square grid aligned with the tiles
(a whole number per tile side, so no Gaussian straddles two colours), are flat along y and overlap
enough (in-plane sigma = ``SIGMA_PER_SPACING`` x spacing) that the composited plane is opaque
and continuous at any distance.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ._arrays import resolve_device, to_warp

__all__ = ["ground_checkerboard", "concatenate_gaussians", "SIGMA_PER_SPACING"]

#: In-plane standard deviation of a ground Gaussian, as a fraction of the grid spacing.
SIGMA_PER_SPACING = 0.7
#: Standard deviation across the plane, as a fraction of the grid spacing (thin, not degenerate).
_THICKNESS_PER_SPACING = 0.01
#: Refuse to build more ground Gaussians than this.
MAX_GROUND_GAUSSIANS = 4_000_000


def _box(extent_m, box) -> tuple[float, float, float, float]:
    if box is not None:
        b = np.asarray(box, dtype=np.float64)
        if b.shape != (4,) or not np.all(np.isfinite(b)) or not (b[0] < b[1] and b[2] < b[3]):
            raise ValueError(f"box must be finite (x_min, x_max, z_min, z_max) with min < max, got {np.asarray(box).tolist()}")
        return tuple(float(x) for x in b)
    if extent_m is None or not (math.isfinite(float(extent_m)) and float(extent_m) > 0.0):
        raise ValueError(f"extent_m must be a positive finite half-size [m] (or give box), got {extent_m!r}")
    e = float(extent_m)
    return -e, e, -e, e


def ground_checkerboard(
    extent_m: float | None = 5.0,
    tile_m: float = 0.5,
    height_m: float = 0.0,
    colors=((0.82, 0.82, 0.82), (0.62, 0.62, 0.62)),
    spacing_m: float | None = None,
    box=None,
    opacity: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Flat Gaussians tiling the plane y = ``height_m`` as a checkerboard.

    Tiles are anchored at the world origin: the tile ``(floor(x / tile_m), floor(z / tile_m))``
    gets ``colors[0]`` when its index sum is even, else ``colors[1]``.

    Args:
        extent_m: Half-size [m]: the plane covers ``[-extent_m, extent_m]^2`` in x and z.
        tile_m: Checker tile side [m], > 0.
        height_m: Plane height (world y) [m].
        colors: The two tile colours, RGB in [0, 1], shape (2, 3).
        spacing_m: Grid spacing [m]; rounded so a whole number ``k >= 1`` of Gaussians fits a tile
            side. Default ``tile_m / 8``, enough for a continuous plane at 512-1080p from ~3 m.
        box: ``(x_min, x_max, z_min, z_max)`` [m] to cover instead of the ``extent_m`` square;
            the grid cells overlapping it are kept (the plane overshoots by < one spacing).
        opacity: Per-Gaussian opacity, in (0, 1].

    Returns:
        ``(means, covariances, colors, opacities)``: [m] (M, 3), [m^2] (M, 3, 3), RGB (M, 3),
        (M,), all float32, ready for ``render.rasterize``.
    """
    x0, x1, z0, z1 = _box(extent_m, box)
    tile_m = float(tile_m)
    if not (math.isfinite(tile_m) and tile_m > 0.0):
        raise ValueError(f"tile_m must be a positive finite length [m], got {tile_m!r}")
    if spacing_m is None:
        per_tile = 8
    else:
        spacing_m = float(spacing_m)
        if not (math.isfinite(spacing_m) and spacing_m > 0.0):
            raise ValueError(f"spacing_m must be a positive finite length [m], got {spacing_m!r}")
        per_tile = max(1, round(tile_m / spacing_m))
    palette = np.asarray(colors, dtype=np.float64)
    if palette.shape != (2, 3) or not np.all((palette >= 0.0) & (palette <= 1.0)):
        raise ValueError(f"colors must be two RGB colours in [0, 1], shape (2, 3), got {np.asarray(colors).tolist()}")
    if not (0.0 < float(opacity) <= 1.0):
        raise ValueError(f"opacity must be in (0, 1], got {opacity!r}")
    if not math.isfinite(float(height_m)):
        raise ValueError(f"height_m must be finite, got {height_m!r}")

    s = tile_m / per_tile
    ix = np.arange(math.floor(x0 / s), math.ceil(x1 / s))
    iz = np.arange(math.floor(z0 / s), math.ceil(z1 / s))
    count = ix.size * iz.size
    if count > MAX_GROUND_GAUSSIANS:
        raise ValueError(
            f"spacing_m must be coarser: a {x1 - x0:g} x {z1 - z0:g} m plane at spacing {s:g} m needs {count} "
            f"Gaussians, more than {MAX_GROUND_GAUSSIANS}"
        )
    gx, gz = np.meshgrid(ix, iz, indexing="ij")
    gx, gz = gx.ravel(), gz.ravel()
    means = np.stack([(gx + 0.5) * s, np.full(count, float(height_m)), (gz + 0.5) * s], axis=1)
    parity = (np.floor_divide(gx, per_tile) + np.floor_divide(gz, per_tile)) % 2
    sigma = SIGMA_PER_SPACING * s
    thickness = _THICKNESS_PER_SPACING * s
    covariances = np.zeros((count, 3, 3))
    covariances[:, 0, 0] = covariances[:, 2, 2] = sigma**2
    covariances[:, 1, 1] = thickness**2
    return (
        means.astype(np.float32),
        covariances.astype(np.float32),
        palette[parity].astype(np.float32),
        np.full(count, float(opacity), np.float32),
    )


_PART_SHAPES = {"means": (3,), "covariances": (3, 3), "colors": (3,), "opacities": ()}


def concatenate_gaussians(*parts) -> tuple:
    """Concatenate Gaussian sets, e.g. an avatar and ``ground_checkerboard(...)``, for one ``rasterize``.

    Args:
        parts: Each a ``(means (N, 3), covariances (N, 3, 3), colors (N, 3), opacities (N,))`` tuple
            of array-likes (colours already evaluated, e.g. by ``colors_from_sh``), or of Warp arrays
            (``wp.vec3`` / ``wp.mat33`` / float32 of shape (N,), or float32 of the NumPy shapes).

    Returns:
        The concatenated ``(means, covariances, colors, opacities)``: float32 NumPy arrays, or, when
        any input is a Warp array, Warp arrays (``wp.vec3``, ``wp.mat33``, ``wp.vec3``, float32, shape
        (sum N,)) on that array's device, copied there (host parts are uploaded).
    """
    if not parts:
        raise ValueError("parts must hold at least one (means, covariances, colors, opacities) tuple, got none")
    for p, part in enumerate(parts):
        if not isinstance(part, (tuple, list)) or len(part) != 4:
            raise ValueError(f"parts[{p}] must be a (means, covariances, colors, opacities) tuple, got {type(part).__name__}")
    if any(isinstance(value, wp.array) for part in parts for value in part):
        return _concatenate_on_device(parts)
    columns: list[list[np.ndarray]] = [[] for _ in _PART_SHAPES]
    for p, part in enumerate(parts):
        n = np.shape(part[0])[0] if np.ndim(part[0]) else -1
        for c, ((name, tail), value) in enumerate(zip(_PART_SHAPES.items(), part)):
            a = np.asarray(value, dtype=np.float32)
            if a.shape != (n, *tail):
                raise ValueError(f"parts[{p}] {name} must have shape {(n, *tail)} (N from means), got {a.shape}")
            columns[c].append(a)
    return tuple(np.concatenate(col) for col in columns)


def _concatenate_on_device(parts) -> tuple:
    """``concatenate_gaussians`` into fresh Warp arrays on the device of the parts' Warp arrays."""
    device = resolve_device(None, [value for part in parts for value in part])
    dtypes = (wp.vec3, wp.mat33, wp.vec3, wp.float32)
    arrays = []
    for p, part in enumerate(parts):
        means = to_warp(f"parts[{p}] means", part[0], wp.vec3, None, device)
        arrays.append([means] + [to_warp(f"parts[{p}] {name}", value, dtype, means.shape[0], device)
                                 for name, value, dtype in zip(list(_PART_SHAPES)[1:], part[1:], dtypes[1:])])
    total = sum(a[0].shape[0] for a in arrays)
    out = tuple(wp.empty(total, dtype=dtype, device=device) for dtype in dtypes)
    start = 0
    for columns in arrays:
        n = columns[0].shape[0]
        if n:
            for dst, src in zip(out, columns):
                wp.copy(dst, src, dest_offset=start, count=n)
        start += n
    return out
