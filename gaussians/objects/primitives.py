"""Simple simulated objects made of Gaussians + particles: a ball, a box, a capsule.

Every maker returns ``(cloud, positions, volumes, is_surface)``: flat surface Gaussians spread
evenly by area, interior particles at the centres of the world-aligned lattice cells
``floor(x / spacing)`` strictly inside the shape, and rest volumes from each particle's share of its
cell's exact inside fraction ``clip(0.5 + d / spacing, 0, 1)`` (``d`` the signed distance of the cell
centre, > 0 inside). PLY objects are in ``gaussians.objects.ply_object``.
"""

from __future__ import annotations

import logging

import numpy as np

from gaussians.core.geometry import frames_from_normals
from gaussians.core.types import GaussianCloud
from gaussians.particles.lattice import cell_volumes
from gaussians.particles.sampling import surface_gaussians

__all__ = ["make_sphere", "make_box", "make_capsule", "fibonacci_sphere", "euler_xyz_matrix"]

logger = logging.getLogger(__name__)

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` evenly spread unit vectors (Fibonacci lattice), shape (n, 3), float64."""
    i = np.arange(n, dtype=np.float64)
    y = 1.0 - 2.0 * (i + 0.5) / n
    r = np.sqrt(np.clip(1.0 - y * y, 0.0, None))
    phi = _GOLDEN_ANGLE * i
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def euler_xyz_matrix(rotation_deg) -> np.ndarray:
    """Rotation matrix of xyz Euler angles [deg]: about the world x axis first, then y, then z.

    Args:
        rotation_deg: ``(rx, ry, rz)`` [deg], 3 finite values.

    Returns:
        ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``, shape (3, 3), float64, acting on column vectors. With y up,
        ``ry`` is the yaw (heading), ``rx`` the pitch and ``rz`` the roll.
    """
    angles = np.asarray(rotation_deg, dtype=np.float64).reshape(-1)
    if angles.shape != (3,) or not np.all(np.isfinite(angles)):
        raise ValueError(f"rotation_deg must be 3 finite angles [deg], got {rotation_deg}")
    cx, cy, cz = np.cos(np.radians(angles))
    sx, sy, sz = np.sin(np.radians(angles))
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


def _check_round_object(center_m, radius_m: float, num_surface_gaussians: int, fill_spacing_m: float,
                        pattern: str) -> np.ndarray:
    """Validate the arguments spheres and capsules share; returns the centre (3,) float64."""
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
    return center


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
    center = _check_round_object(center_m, radius_m, num_surface_gaussians, fill_spacing_m, pattern)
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
    rotation_deg=(0.0, 0.0, 0.0),
) -> tuple[GaussianCloud, np.ndarray, np.ndarray, np.ndarray]:
    """A box: flat surface Gaussians on square grids over its faces plus interior lattice particles
    (same outputs and conventions as ``make_sphere``).

    Args:
        size_m: Edge lengths [m] along the box's own x, y, z axes, one value or three, each > 0.
        center_m: Centre [m], 3 values.
        color_rgb: Colour of the +-x and +-z faces; the +-y faces (top, bottom) get ``secondary_rgb``
            so that a tumble is visible.
        num_surface_gaussians: About how many surface Gaussians (split over the faces by area).
        fill_spacing_m: Interior lattice spacing and volume cell size [m].
        rotation_deg: Orientation of the box, xyz Euler angles [deg] (``euler_xyz_matrix``); (0, 0, 0)
            is axis-aligned. The lattice stays world-aligned; the inside fractions use the signed
            distance in the box's frame.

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
    rot = euler_xyz_matrix(rotation_deg)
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
            pts.append(center + p @ rot.T)
            nrm.append(n @ rot.T)
            col.append(np.tile(secondary_rgb if axis == 1 else color_rgb, (len(p), 1)))
    points, normals, rgb = np.concatenate(pts), np.concatenate(nrm), np.concatenate(col).astype(np.float64)
    cloud = surface_gaussians(points, normals, np.full(len(points), d), rgb, tangent_scale=0.55)
    n_surf = len(points)

    def signed(p: np.ndarray) -> np.ndarray:  # > 0 inside (exact inside, lower bound outside)
        return np.min(half - np.abs((p - center) @ rot), axis=1)  # rows (p - c) @ R = R^T (p - c)

    reach = np.abs(rot) @ half  # half extents of the rotated box's world bounding box
    interior = _lattice_inside(center - reach, center + reach, s, lambda p: signed(p) > 0.25 * s)
    positions = np.concatenate([points, interior]).astype(np.float32)
    volumes = cell_volumes(positions, s, lambda cells: np.clip(0.5 + signed((cells + 0.5) * s) / s, 0.0, 1.0))
    is_surface = np.zeros(len(positions), bool)
    is_surface[:n_surf] = True
    logger.info("box %s m: %d surface + %d interior particles, volume %.3g m^3 (exact %.3g)",
                np.round(size, 3).tolist(), n_surf, len(interior), float(volumes.sum()), float(np.prod(size)))
    return cloud, positions, volumes, is_surface


def _segment_distance(p: np.ndarray, start: np.ndarray, axis: np.ndarray, length: float) -> np.ndarray:
    """Distance [m] of points ``p`` (M, 3) to the segment ``start + t * axis``, t in [0, length], (M,)."""
    t = np.clip((p - start) @ axis, 0.0, length)
    return np.linalg.norm(p - (start + t[:, None] * axis), axis=1)


def make_capsule(
    radius_m: float,
    length_m: float,
    center_m,
    axis=(0.0, 1.0, 0.0),
    color_rgb=(0.2, 0.55, 0.9),
    num_surface_gaussians: int = 3000,
    fill_spacing_m: float = 0.01,
    pattern: str = "octants",
    secondary_rgb=(0.95, 0.95, 0.95),
) -> tuple[GaussianCloud, np.ndarray, np.ndarray, np.ndarray]:
    """A capsule (a cylinder with two hemispherical caps): flat surface Gaussians spread evenly by area
    plus interior lattice particles (same outputs and conventions as ``make_sphere``).

    The surface Gaussians are split between the cylinder (area 2 pi r L) and the two caps (4 pi r^2)
    by area: the cylinder gets rings of points one surface step ``h = sqrt(area / S)`` apart (each
    ring turned by half a step), the caps the two halves of a Fibonacci sphere. Inside fractions use
    the exact signed distance ``d = radius - dist(point, axis segment)``.

    Args:
        radius_m: Radius of the cylinder and caps [m] > 0.
        length_m: Length of the cylinder part [m] >= 0 (0 gives a ball); the whole capsule is
            ``length_m + 2 radius_m`` long.
        center_m: Centre [m], 3 values (the middle of the axis segment).
        axis: Direction of the capsule's axis, 3 values, non-zero (normalised here).
        color_rgb: Main colour in [0, 1].
        num_surface_gaussians: About how many surface Gaussians S >= 12 (the cylinder's ring grid
            rounds its share).
        fill_spacing_m: Interior lattice spacing and volume cell size [m], in (0, radius_m).
        pattern: ``"octants"`` (``color_rgb`` / ``secondary_rgb`` by the sign of x*y*z in the capsule
            frame, y along the axis, so that rolling and tumbling are visible), ``"stripe"`` (a band
            along the axis over both caps, local |x| < r/4) or ``"none"``.
        secondary_rgb: Second colour of the pattern.

    Returns:
        ``(cloud, positions (P, 3) float32, volumes (P,) float32, is_surface (P,) bool)``; particle
        i < S' is Gaussian i (S' the actual count); total volume ~ pi r^2 L + 4/3 pi r^3.
    """
    center = _check_round_object(center_m, radius_m, num_surface_gaussians, fill_spacing_m, pattern)
    direction = np.asarray(axis, dtype=np.float64).reshape(-1)
    if direction.shape != (3,) or not np.all(np.isfinite(direction)) or np.linalg.norm(direction) < 1e-9:
        raise ValueError(f"axis must be 3 finite values, not all zero, got {axis}")
    if not (np.isfinite(length_m) and length_m >= 0):
        raise ValueError(f"length_m must be >= 0 (the cylinder part) [m], got {length_m}")
    r, length, s = float(radius_m), float(length_m), float(fill_spacing_m)
    a = direction / np.linalg.norm(direction)
    t1, t2, _ = frames_from_normals(a[None])[0].T
    frame = np.stack([t2, a, t1], axis=1)  # columns: local x, y (the axis), z; right-handed
    area_cyl, area_caps = 2.0 * np.pi * r * length, 4.0 * np.pi * r * r
    h = np.sqrt((area_cyl + area_caps) / num_surface_gaussians)  # surface step

    n_caps = max(12, int(round(num_surface_gaussians * area_caps / (area_cyl + area_caps))))
    dirs = fibonacci_sphere(n_caps)  # local frame: y along the axis
    caps = dirs * r
    caps[:, 1] += np.where(dirs[:, 1] >= 0.0, 0.5 * length, -0.5 * length)
    n_rings = int(round(length / h)) if length > 0 else 0
    n_around = max(6, int(round(2.0 * np.pi * r / h)))
    ring = np.arange(n_rings)
    phi = 2.0 * np.pi * (np.arange(n_around)[None, :] + 0.5 * (ring[:, None] % 2)) / n_around
    yy = np.broadcast_to(((ring + 0.5) / max(n_rings, 1) * length - 0.5 * length)[:, None], phi.shape)
    side = np.stack([np.cos(phi).ravel(), np.zeros(phi.size), np.sin(phi).ravel()], axis=1)  # unit normals
    local_points = np.concatenate([caps, side * r + np.stack([np.zeros(phi.size), yy.ravel(), np.zeros(phi.size)], 1)])
    local_normals = np.concatenate([dirs, side])
    n_surf = len(local_points)
    points = center + local_points @ frame.T
    normals = local_normals @ frame.T
    main = np.asarray(color_rgb, dtype=np.float64)
    second = np.asarray(secondary_rgb, dtype=np.float64)
    if pattern == "octants":
        use_second = np.prod(local_points, axis=1) < 0
    elif pattern == "stripe":
        use_second = np.abs(local_points[:, 0]) < 0.25 * r
    else:
        use_second = np.zeros(n_surf, bool)
    rgb = np.where(use_second[:, None], second, main)
    cloud = surface_gaussians(points, normals, np.full(n_surf, 1.075 * h), rgb)

    start = center - 0.5 * length * a

    def signed(p: np.ndarray) -> np.ndarray:  # exact signed distance, > 0 inside
        return r - _segment_distance(p, start, a, length)

    reach = 0.5 * length * np.abs(a) + r  # half extents of the world bounding box
    interior = _lattice_inside(center - reach, center + reach, s, lambda p: signed(p) > 0.25 * s)
    positions = np.concatenate([points, interior]).astype(np.float32)
    volumes = cell_volumes(positions, s, lambda cells: np.clip(0.5 + signed((cells + 0.5) * s) / s, 0.0, 1.0))
    is_surface = np.zeros(len(positions), bool)
    is_surface[:n_surf] = True
    logger.info("capsule r=%.3f m L=%.3f m: %d surface + %d interior particles, volume %.3g m^3 (exact %.3g)",
                r, length, n_surf, len(interior), float(volumes.sum()), np.pi * r * r * length + 4.0 / 3.0 * np.pi * r**3)
    return cloud, positions, volumes, is_surface
