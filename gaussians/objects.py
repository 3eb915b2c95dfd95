"""Simple simulated objects made of Gaussians + particles (a ball)."""

from __future__ import annotations

import logging

import numpy as np

from ._types import GaussianCloud
from .particles import cell_volumes
from .sampling import surface_gaussians

__all__ = ["make_sphere", "make_box", "fibonacci_sphere"]

logger = logging.getLogger(__name__)

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` evenly spread unit vectors (Fibonacci lattice), shape (n, 3), float64."""
    i = np.arange(n, dtype=np.float64)
    y = 1.0 - 2.0 * (i + 0.5) / n
    r = np.sqrt(np.clip(1.0 - y * y, 0.0, None))
    phi = _GOLDEN_ANGLE * i
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def make_sphere(
    radius_m: float,
    center_m,
    color_rgb=(0.95, 0.95, 0.95),
    num_surface_gaussians: int = 3000,
    fill_spacing_m: float = 0.01,
    pattern: str = "octants",
    secondary_rgb=(0.08, 0.08, 0.10),
) -> tuple[GaussianCloud, np.ndarray, np.ndarray, np.ndarray]:
    """A ball: flat surface Gaussians on a Fibonacci lattice plus interior lattice particles.

    Args:
        radius_m: Radius [m] > 0.
        center_m: Centre [m], 3 values.
        color_rgb: Main colour in [0, 1].
        num_surface_gaussians: Number of surface Gaussians S >= 12.
        fill_spacing_m: Interior lattice spacing and volume cell size [m] > 0.
        pattern: ``"octants"`` (alternate ``color_rgb`` / ``secondary_rgb`` by the sign of
            x*y*z in the ball frame, so any rotation is visible), ``"stripe"`` (a band around the
            equator of the ball's x axis) or ``"none"``.
        secondary_rgb: Second colour of the pattern.

    Returns:
        ``(cloud, positions, volumes, is_surface)``: the S Gaussians; particle positions [m]
        (P, 3) float32, where particle i < S is Gaussian i and the rest are interior lattice points
        (world-aligned cells ``floor(x / spacing)``, centres strictly inside ``radius - spacing/4``);
        rest volumes [m^3] (P,) float32 from each particle's share of its cell's inside fraction
        (total ~ 4/3 pi r^3); surface mask (P,) bool.
    """
    center = np.asarray(center_m, dtype=np.float64).reshape(-1)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center_m must be 3 finite values [m], got {center_m}")
    if not (np.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    if num_surface_gaussians < 12:
        raise ValueError(f"num_surface_gaussians must be >= 12, got {num_surface_gaussians}")
    if not (np.isfinite(fill_spacing_m) and 0 < fill_spacing_m < radius_m):
        raise ValueError(f"fill_spacing_m must be in (0, radius_m={radius_m}), got {fill_spacing_m}")
    if pattern not in ("octants", "stripe", "none"):
        raise ValueError(f"pattern must be 'octants', 'stripe' or 'none', got {pattern!r}")
    r = float(radius_m)
    s = float(fill_spacing_m)
    dirs = fibonacci_sphere(num_surface_gaussians)
    points = center + r * dirs
    spacing = np.full(num_surface_gaussians, np.sqrt(4.0 * np.pi * r * r / num_surface_gaussians) * 1.075)
    main = np.asarray(color_rgb, dtype=np.float64)
    second = np.asarray(secondary_rgb, dtype=np.float64)
    if pattern == "octants":
        use_second = np.prod(dirs, axis=1) < 0
    elif pattern == "stripe":
        use_second = np.abs(dirs[:, 0]) < 0.25
    else:
        use_second = np.zeros(num_surface_gaussians, bool)
    rgb = np.where(use_second[:, None], second, main)
    cloud = surface_gaussians(points, dirs, spacing, rgb)

    lo = np.floor((center - r) / s).astype(np.int64)
    hi = np.floor((center + r) / s).astype(np.int64)
    axes = [np.arange(lo[d], hi[d] + 1) for d in range(3)]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    centers = (cells + 0.5) * s
    interior = centers[np.linalg.norm(centers - center, axis=1) < r - 0.25 * s]
    positions = np.concatenate([points, interior]).astype(np.float32)

    def inside_fraction(occupied: np.ndarray) -> np.ndarray:
        signed = r - np.linalg.norm((occupied + 0.5) * s - center, axis=1)
        return np.clip(0.5 + signed / s, 0.0, 1.0)

    volumes = cell_volumes(positions, s, inside_fraction)
    is_surface = np.zeros(len(positions), bool)
    is_surface[:num_surface_gaussians] = True
    logger.info(
        "sphere r=%.3f m: %d surface + %d interior particles, volume %.3g m^3 (exact %.3g)",
        r, num_surface_gaussians, len(interior), float(volumes.sum()), 4.0 / 3.0 * np.pi * r**3,
    )
    return cloud, positions, volumes, is_surface


def _lattice_inside(lo: np.ndarray, hi: np.ndarray, s: float, inside) -> np.ndarray:
    """Centres of the world-aligned ``s`` cells over [lo, hi] for which ``inside(points)`` holds."""
    a = np.floor(lo / s).astype(np.int64)
    b = np.floor(hi / s).astype(np.int64)
    cells = np.stack(np.meshgrid(*[np.arange(a[d], b[d] + 1) for d in range(3)], indexing="ij"), -1).reshape(-1, 3)
    centers = (cells + 0.5) * s
    return centers[inside(centers)]


def make_box(
    size_m,
    center_m,
    color_rgb=(0.9, 0.45, 0.1),
    num_surface_gaussians: int = 3000,
    fill_spacing_m: float = 0.01,
    secondary_rgb=(0.95, 0.95, 0.95),
) -> tuple[GaussianCloud, np.ndarray, np.ndarray, np.ndarray]:
    """An axis-aligned box: flat surface Gaussians on square grids over its faces plus interior
    lattice particles (same outputs and conventions as ``make_sphere``).

    Args:
        size_m: Edge lengths [m], one value or three (x, y, z), each > 0.
        center_m: Centre [m], 3 values.
        color_rgb: Colour of the +-x and +-z faces; the +-y faces (top, bottom) get ``secondary_rgb``
            so that a tumble is visible.
        num_surface_gaussians: About how many surface Gaussians (split over the faces by area).
        fill_spacing_m: Interior lattice spacing and volume cell size [m].

    Returns:
        ``(cloud, positions (P, 3) float32, volumes (P,) float32, is_surface (P,) bool)``.
    """
    size = np.broadcast_to(np.asarray(size_m, dtype=np.float64), (3,)).copy()
    center = np.asarray(center_m, dtype=np.float64).reshape(-1)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center_m must be 3 finite values [m], got {center_m}")
    if not np.all(np.isfinite(size) & (size > 0)):
        raise ValueError(f"size_m must be positive edge lengths [m], got {size_m}")
    if num_surface_gaussians < 24:
        raise ValueError(f"num_surface_gaussians must be >= 24, got {num_surface_gaussians}")
    s = float(fill_spacing_m)
    if not (np.isfinite(s) and 0 < s < size.min()):
        raise ValueError(f"fill_spacing_m must be in (0, smallest edge {size.min()}), got {fill_spacing_m}")
    half = 0.5 * size
    area = 2.0 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
    d = np.sqrt(area / num_surface_gaussians)  # square-grid step
    pts, nrm, col = [], [], []
    for axis in range(3):  # 6 faces: a loop of 3 x 2
        u, v = [a for a in range(3) if a != axis]
        nu, nv = max(1, int(round(size[u] / d))), max(1, int(round(size[v] / d)))
        gu = (np.arange(nu) + 0.5) / nu * size[u] - half[u]
        gv = (np.arange(nv) + 0.5) / nv * size[v] - half[v]
        uu, vv = np.meshgrid(gu, gv, indexing="ij")
        for sign in (-1.0, 1.0):
            p = np.zeros((uu.size, 3))
            p[:, u], p[:, v], p[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(center + p)
            nrm.append(n)
            col.append(np.tile(secondary_rgb if axis == 1 else color_rgb, (len(p), 1)))
    points, normals, rgb = np.concatenate(pts), np.concatenate(nrm), np.concatenate(col).astype(np.float64)
    cloud = surface_gaussians(points, normals, np.full(len(points), d), rgb, tangent_scale=0.55)
    n_surf = len(points)

    def signed(p: np.ndarray) -> np.ndarray:  # > 0 inside (exact inside, lower bound outside)
        return np.min(half - np.abs(p - center), axis=1)

    interior = _lattice_inside(center - half, center + half, s, lambda p: signed(p) > 0.25 * s)
    positions = np.concatenate([points, interior]).astype(np.float32)
    volumes = cell_volumes(positions, s, lambda cells: np.clip(0.5 + signed((cells + 0.5) * s) / s, 0.0, 1.0))
    is_surface = np.zeros(len(positions), bool)
    is_surface[:n_surf] = True
    logger.info("box %s m: %d surface + %d interior particles, volume %.3g m^3 (exact %.3g)",
                np.round(size, 3).tolist(), n_surf, len(interior), float(volumes.sum()), float(np.prod(size)))
    return cloud, positions, volumes, is_surface
