"""Evenly spread (blue-noise) points on a triangle mesh, and flat surface Gaussians on them.

Method: draw ``oversample * n`` area-weighted random candidates on the mesh, start from ``n`` of
them and run a few Lloyd iterations (each site moves to the centroid of the candidates nearest to
it, then back onto the surface). The result is a centroidal-Voronoi-like, evenly spread set in well
under a second for ~15k points. ``scipy`` is imported inside the functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gaussians.core.geometry import frames_from_normals, quat_from_matrix, triangle_areas, vertex_normals
from gaussians.core.types import SH_C0, GaussianCloud

__all__ = ["SurfaceSamples", "sample_surface", "surface_gaussians", "rgb_to_sh_dc", "logit"]


@dataclass
class SurfaceSamples:
    """Points on a triangle mesh.

    Attributes:
        points: Positions on the surface [m], shape (N, 3), float64.
        face_ids: Triangle index of each point, shape (N,), int64.
        barycentrics: Barycentric coordinates in that triangle (sum 1), shape (N, 3), float64.
        normals: Unit outward normals (interpolated vertex normals), shape (N, 3), float64.
        spacing: Local sample spacing [m] (mean distance to the 6 nearest other samples), shape (N,).
    """

    points: np.ndarray
    face_ids: np.ndarray
    barycentrics: np.ndarray
    normals: np.ndarray
    spacing: np.ndarray


def _random_on_faces(v: np.ndarray, f: np.ndarray, cdf: np.ndarray, m: int, rng: np.random.Generator):
    face = np.searchsorted(cdf, rng.random(m) * cdf[-1], side="right").clip(0, len(f) - 1)
    r1 = np.sqrt(rng.random(m))
    r2 = rng.random(m)
    bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    pts = np.einsum("mk,mkd->md", bary, v[f[face]])
    return face, bary, pts


def _project_to_triangles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Approximate closest points of ``p`` (M, 3) on triangles ``tri`` (M, 3, 3): plane projection,
    barycentrics clamped to the triangle. Returns ``(points, barycentrics)``."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e0, e1, d = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", e0, e0)
    d01 = np.einsum("ij,ij->i", e0, e1)
    d11 = np.einsum("ij,ij->i", e1, e1)
    d20 = np.einsum("ij,ij->i", d, e0)
    d21 = np.einsum("ij,ij->i", d, e1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1 - v - w, v, w], axis=1), 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    return np.einsum("mk,mkd->md", bary, tri), bary


def sample_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    num_samples: int,
    seed: int = 0,
    face_mask: np.ndarray | None = None,
    oversample: int = 12,
    iterations: int = 8,
) -> SurfaceSamples:
    """Evenly spread, area-weighted points on a triangle mesh.

    Args:
        vertices: Mesh vertices [m], shape (V, 3).
        faces: Triangles, shape (T, 3), integer.
        num_samples: N >= 1.
        seed: Random seed (deterministic output for a given seed).
        face_mask: Optional boolean mask (T,) of the triangles to sample; all by default.
        oversample: Random candidates per sample (density of the Lloyd discretisation).
        iterations: Lloyd iterations.

    Returns:
        The samples (see ``SurfaceSamples``).
    """
    from scipy.spatial import cKDTree

    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    areas = triangle_areas(v, f)
    if face_mask is not None:
        areas = np.where(face_mask, areas, 0.0)
    if areas.sum() <= 0:
        raise ValueError(f"the sampled faces must have a positive total area, got {areas.sum()}")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas)
    m = max(oversample, 1) * num_samples
    cand_face, cand_bary, cand = _random_on_faces(v, f, cdf, m, rng)
    cand_tree = cKDTree(cand)
    site_idx = rng.choice(m, size=num_samples, replace=False)
    sites = cand[site_idx]
    site_face = cand_face[site_idx]
    site_bary = cand_bary[site_idx]
    for it in range(iterations):
        _, owner = cKDTree(sites).query(cand, workers=-1)
        counts = np.bincount(owner, minlength=num_samples)
        sums = np.stack([np.bincount(owner, weights=cand[:, d], minlength=num_samples) for d in range(3)], axis=1)
        has = counts > 0
        centroid = np.where(has[:, None], sums / np.maximum(counts, 1)[:, None], sites)
        _, snap = cand_tree.query(centroid, workers=-1)
        # Sites that collapsed onto the same candidate are re-seeded at random candidates.
        _, first = np.unique(snap, return_index=True)
        dup = np.ones(num_samples, bool)
        dup[first] = False
        if dup.any():
            snap[dup] = rng.choice(m, size=int(dup.sum()), replace=False)
            centroid[dup] = cand[snap[dup]]
        site_face = cand_face[snap]
        sites, site_bary = _project_to_triangles(centroid, v[f[site_face]])
    vn = vertex_normals(v, f)
    normals = np.einsum("nk,nkd->nd", site_bary, vn[f[site_face]])
    tri = v[f[site_face]]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    bad = (norm[:, 0] < 1e-8) | (np.einsum("ij,ij->i", normals, face_n) <= 0)
    normals = np.where(bad[:, None], face_n, normals)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    k = min(6, num_samples - 1)
    if k > 0:
        dist, _ = cKDTree(sites).query(sites, k=k + 1, workers=-1)
        spacing = dist[:, 1:].mean(axis=1)
    else:
        spacing = np.full(num_samples, np.sqrt(areas.sum()))
    return SurfaceSamples(sites, site_face, site_bary, normals, spacing)


def logit(p: float | np.ndarray) -> np.ndarray:
    """``log(p / (1 - p))``."""
    p = np.asarray(p, dtype=np.float64)
    return np.log(p / (1.0 - p))


def rgb_to_sh_dc(rgb: np.ndarray) -> np.ndarray:
    """SH degree-0 coefficients ``(rgb - 0.5) / SH_C0`` of colours in [0, 1], shape (N, 3) -> (N, 1, 3) float32."""
    rgb = np.asarray(rgb, dtype=np.float64)
    return ((rgb - 0.5) / SH_C0).astype(np.float32)[:, None, :]


def surface_gaussians(
    points: np.ndarray,
    normals: np.ndarray,
    spacing: np.ndarray,
    rgb: np.ndarray,
    tangent_scale: float = 0.6,
    normal_ratio: float = 0.15,
    opacity: float = 0.95,
) -> GaussianCloud:
    """Flat Gaussians lying along a surface (degree-0 SH).

    Args:
        points: Centres [m], shape (N, 3).
        normals: Unit surface normals, shape (N, 3); the Gaussian's local z axis.
        spacing: Local sample spacing [m], shape (N,).
        rgb: Colours in [0, 1], shape (N, 3).
        tangent_scale: Tangent standard deviation as a fraction of the spacing (0.6 closes the
            surface with neighbours overlapping).
        normal_ratio: Normal standard deviation as a fraction of the tangent one.
        opacity: Opacity in (0, 1).

    Returns:
        The cloud: quaternions from the (tangent1, tangent2, normal) frame, ``log_scales =
        log(tangent_scale * spacing) x2, log(normal_ratio * tangent_scale * spacing)``.
    """
    if not 0.0 < opacity < 1.0:
        raise ValueError(f"opacity must be in (0, 1), got {opacity}")
    spacing = np.asarray(spacing, dtype=np.float64)
    if np.any(~np.isfinite(spacing)) or np.any(spacing <= 0):
        raise ValueError(f"spacing must be positive and finite, got min {spacing.min()}")
    frames = frames_from_normals(normals)
    quats = quat_from_matrix(frames)
    st = tangent_scale * spacing
    log_scales = np.log(np.stack([st, st, normal_ratio * st], axis=1))
    n = len(points)
    return GaussianCloud(
        means=np.asarray(points, dtype=np.float32),
        log_scales=log_scales.astype(np.float32),
        quats=quats.astype(np.float32),
        opacity_logits=np.full(n, logit(opacity), dtype=np.float32),
        sh=rgb_to_sh_dc(rgb),
    )
