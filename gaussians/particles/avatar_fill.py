"""Simulation particles of an avatar: surface Gaussians + interior lattice + bone particles.

Order (see ``AvatarParticles``): the N surface Gaussians first (particle i = Gaussian i), then the
interior filling, then the bone particles.

* Interior: centres of the cells of the world-aligned lattice ``cell = floor(x / spacing)`` that
  lie strictly inside the closed body mesh (generalised winding number > 0.5, robust to small
  holes and to the extra closed parts of the mesh) and at least ``0.2 * spacing`` from its surface.
  Their skinning weights are the inverse-distance weighted blend of the weights of the
  ``k_neighbors`` nearest surface Gaussians (canonical space), reduced to the top ``k_weights``.
* Bones: for each rig bone long enough and inside the body, disks of a small square lattice
  (step ``bone_spacing_m``) at stations every ~``bone_spacing_m`` along the head -> tail segment
  (end points left out, so neighbouring bones do not pile up at a shared joint). A station's disk
  radius is ``min(cap, 0.5 * distance from the station to the surface)``: the particles fill a
  capsule-like tube that stays well inside the body even where a bone end touches the skin. At
  least two stations and at least a centre + 4-point cross per station, so every bone has >= 10
  non-collinear particles and Kabsch fits its full rotation (also about the bone axis). Kind
  ``BONE``, ``bone_ids`` = the joint, weight 1 on it.
* Volumes: every particle (of any kind) is binned into the ``spacing`` lattice cells. A cell's
  volume is ``spacing^3`` times its inside fraction, estimated from the signed distance ``d`` of
  its centre to the surface as ``clip(0.5 + d / spacing, 0, 1)`` (1 deep inside); it is shared
  equally by the particles in the cell: ``volume = spacing^3 * fraction / count`` (floored at 2%
  of ``spacing^3 / count`` so no particle is massless). The total is therefore close to the mesh
  volume (within ~1% for the Anny avatar at 0.0125-0.02 m).

* OSSO-style bone meshes (``bone_meshes``, see ``gaussians.particles.bone_meshes`` for the file layout): a
  bone with a part mesh gets the ``bone_spacing_m`` lattice cell centres inside that mesh (and inside
  the body; a point in two parts goes to the one it is deepest in) instead of its capsule; bones
  without a mesh, or whose mesh leaves fewer than 10 non-collinear particles inside the body, keep
  their capsule (logged). ``bone_downsample = k`` then thins every bone's particles ~k-fold with a
  per-bone voxel grid (>= 10 non-collinear kept per bone), as the paper does (k = 10) on its OSSO
  cloud. With the defaults (no meshes, k = 1) the bone particles are the capsules above, unchanged.

* Without a mesh (or with ``interior="gaussians"``, e.g. a trained PLY whose garments leave the
  template), the interior comes from the Gaussians themselves (``gaussians.particles.gaussian_fill``: a
  density grid, flood fill and bounded ray parity), the volumes from that fill's cell fractions,
  and the bone radii from the distance to the nearest Gaussian.
* ``visible``: surface Gaussians are rendered; the interior only with ``render_interior``.

Warp (mesh queries) and scipy are imported inside ``fill_avatar``.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from gaussians.core.geometry import frames_from_normals, mesh_volume
from gaussians.core.skinning import dense_weights, topk_weights
from gaussians.core.types import Avatar, AvatarParticles, ParticleKind
from gaussians.particles.bone_meshes import merge_bone_particles
from gaussians.particles.lattice import cell_volumes

__all__ = ["fill_avatar", "cell_volumes"]  # cell_volumes lives in gaussians.particles.lattice

logger = logging.getLogger(__name__)


def _mesh_inside_fraction(query, spacing: float):
    """Inside fraction of lattice cells from the signed distance ``d`` of their centres (> 0 inside):
    ``clip(0.5 + d / spacing, 0, 1)``, exact for a surface plane parallel to a cell face and
    unbiased on average for other orientations."""

    def fraction(cells: np.ndarray) -> np.ndarray:
        centers = (cells + 0.5) * spacing
        dist = query.unsigned_distance(centers, max_dist=spacing)
        signed = np.where(query.inside(centers, band=2.5 * spacing), dist, -dist)
        return np.clip(0.5 + signed / spacing, 0.0, 1.0)

    return fraction


class _GaussianShellQuery:
    """The inside / distance queries of ``MeshQuery`` for an avatar without a mesh: inside = an
    inside or shell cell of a ``GaussianFill``, or a point whose six axis rays all meet the shell
    within 0.1 m (a thin limb at a coarse spacing may have no inside cells); distance = to the
    nearest shell Gaussian's mean."""

    def __init__(self, fill, shell_means: np.ndarray):
        from scipy.spatial import cKDTree

        self.fill = fill
        self.tree = cKDTree(np.asarray(shell_means, np.float64))

    def winding_inside(self, points: np.ndarray) -> np.ndarray:
        return self.fill.contains(points, include_shell=True) | self.fill.surrounded(points, 0.1)

    def inside(self, points: np.ndarray, band: float = 0.0) -> np.ndarray:
        return self.winding_inside(points)

    def unsigned_distance(self, points: np.ndarray, max_dist: float = 1.0e6) -> np.ndarray:
        points = np.asarray(points, np.float64).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0, np.float32)
        d, _ = self.tree.query(points, distance_upper_bound=max_dist, workers=-1)
        return np.minimum(d, max_dist).astype(np.float32)


def _station_disk(radius: float, step: float) -> np.ndarray:
    """2D offsets (n, 2) of a bone station: the ``step`` lattice within ``radius``, or, when that
    has fewer than 5 points, a centre + cross at ``0.9 * radius``."""
    m = int(np.floor(radius / step))
    grid = np.arange(-m, m + 1) * step
    gu, gv = np.meshgrid(grid, grid, indexing="ij")
    disk = np.stack([gu.ravel(), gv.ravel()], axis=1)
    disk = disk[np.einsum("ij,ij->i", disk, disk) <= radius**2 + 1e-12]
    if len(disk) < 5:
        r = 0.9 * radius
        disk = np.array([[0.0, 0.0], [r, 0.0], [-r, 0.0], [0.0, r], [0.0, -r]])
    return disk


def _bone_particles(
    query, rig, spacing_b: float, radius_cap: float, min_length: float, min_radius: float = 5e-4
) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Bone particle positions (B, 3) and joint ids (B,), plus a per-bone count for the log.

    Stations every ~``spacing_b`` along the segment (at least 2, end points excluded); each
    station's radius is ``min(radius_cap, 0.5 * distance from the station to the surface)``, so a
    bone whose tail touches the skin (Head, feet) still gets wide stations along its middle.
    """
    heads, tails = rig.heads.astype(np.float64), rig.tails.astype(np.float64)
    all_pos, all_ids, report = [], [], {}
    for j, name in enumerate(rig.joint_names):  # <= ~100 bones: a Python loop is fine here
        report[name] = 0
        seg = tails[j] - heads[j]
        length = float(np.linalg.norm(seg))
        if length < min_length:
            continue
        n_axis = max(2, int(round(length / spacing_b)))
        along = (np.arange(n_axis) + 0.5) * (length / n_axis)
        axis = seg / length
        stations = heads[j] + along[:, None] * axis
        inside = query.winding_inside(stations)
        radius = np.minimum(radius_cap, 0.5 * query.unsigned_distance(stations, max_dist=1.0))
        keep = inside & (radius >= min_radius)
        if keep.sum() < 2 or keep.mean() < 0.5:
            continue
        frame = frames_from_normals(axis[None])[0]  # columns t1, t2, axis
        pos = []
        for a, r in zip(along[keep], radius[keep]):  # stations of one bone (tens)
            disk = _station_disk(float(r), spacing_b)
            local = np.concatenate([disk, np.full((len(disk), 1), a)], axis=1)
            pos.append(heads[j] + local @ frame.T)
        pos = np.concatenate(pos)
        all_pos.append(pos)
        all_ids.append(np.full(len(pos), j, np.int32))
        report[name] = len(pos)
    if not all_pos:
        return np.zeros((0, 3)), np.zeros(0, np.int32), report
    return np.concatenate(all_pos), np.concatenate(all_ids), report


def fill_avatar(
    avatar: Avatar,
    spacing_m: float,
    bone_spacing_m: float | None = None,
    bone_radius_cap_m: float = 0.03,
    k_weights: int = 4,
    k_neighbors: int = 8,
    min_bone_length_m: float = 0.015,
    device=None,
    bone_meshes: dict | None = None,
    bone_downsample: int = 1,
    interior: str = "auto",
    fill_min_opacity: float = 0.05,
    render_interior: bool = False,
) -> AvatarParticles:
    """Simulation particles of an avatar in canonical space (method in the module docstring).

    Args:
        avatar: An avatar with a closed body mesh (``mesh_vertices``/``mesh_faces``).
        spacing_m: Interior lattice spacing and volume cell size [m], e.g. 0.0125-0.02.
        bone_spacing_m: Bone lattice step [m]; ``spacing_m / 2`` when None.
        bone_radius_cap_m: Largest bone cylinder radius [m].
        k_weights: Skinning influences per particle.
        k_neighbors: Surface Gaussians blended for an interior particle's weights.
        min_bone_length_m: Bones shorter than this [m] get no particles.
        device: Warp device for the mesh queries (None = Warp's default).
        bone_meshes: Optional OSSO-style part meshes ``{joint index: (vertices (V, 3), faces (T, 3))}``
            (``gaussians.read_bone_meshes``): the bones they cover get the lattice (step
            ``bone_spacing_m``) inside their mesh and inside the body instead of a capsule; the others
            keep capsules (logged). None = capsules for every bone.
        bone_downsample: Voxel-grid downsampling factor of the bone particles (mesh and capsule),
            ``gaussians.voxel_downsample``; 1 keeps all (the paper uses 10 on its OSSO cloud).

        interior: Where the interior comes from: ``"mesh"`` (the inside test against the avatar's
            closed body mesh), ``"gaussians"`` (``gaussians.fill_from_gaussians``: a density grid
            of the Gaussians plus flood fill and bounded ray parity; bone radii then come from
            the distance to the nearest Gaussian) or ``"auto"`` (the mesh when the avatar has one).
        fill_min_opacity: With ``interior="gaussians"``, Gaussians below this opacity do not
            form the shell (they are still simulated and rendered).
        render_interior: Mark the interior filling visible (``AvatarParticles.visible``), so it is
            rendered too (as PhysGaussian does for filled particles); bones are never visible.

    Returns:
        The particles (surface, interior, bone), float32 / int32 arrays.
    """
    import warp as wp
    from scipy.spatial import cKDTree

    from gaussians.particles.mesh_query import MeshQuery

    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be a positive number of metres, got {spacing_m}")
    bone_spacing_m = 0.5 * spacing_m if bone_spacing_m is None else bone_spacing_m
    if not (np.isfinite(bone_spacing_m) and bone_spacing_m > 0):
        raise ValueError(f"bone_spacing_m must be a positive number of metres, got {bone_spacing_m}")
    has_mesh = avatar.mesh_vertices is not None and avatar.mesh_faces is not None
    if interior not in ("auto", "mesh", "gaussians"):
        raise ValueError(f"interior must be 'auto', 'mesh' or 'gaussians', got {interior!r}")
    mode = ("mesh" if has_mesh else "gaussians") if interior == "auto" else interior
    if mode == "mesh" and not has_mesh:
        raise ValueError(f"avatar {avatar.name!r} must have a body mesh to be filled from it, got mesh_vertices=None "
                         "(use interior='gaussians')")
    if mode == "mesh":
        n_cells = np.prod(np.ptp(avatar.mesh_vertices, axis=0) / spacing_m + 2)
        if n_cells > 5e7:
            raise ValueError(f"spacing_m must give at most 5e7 lattice cells over the body, got {n_cells:.3g} for {spacing_m} m")
    t0 = time.perf_counter()
    s = float(spacing_m)
    with wp.ScopedDevice(device):
        if mode == "mesh":
            query = MeshQuery(avatar.mesh_vertices, avatar.mesh_faces)
            lo = np.floor(avatar.mesh_vertices.min(axis=0) / s).astype(np.int64)
            hi = np.floor(avatar.mesh_vertices.max(axis=0) / s).astype(np.int64)
            axes = [np.arange(lo[d], hi[d] + 1) for d in range(3)]
            cells = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            centers = (cells + 0.5) * s
            inside = query.inside(centers, band=2.5 * s)
            interior = centers[inside]
            interior = interior[query.unsigned_distance(interior, max_dist=0.2 * s) >= 0.2 * s]
        else:
            from gaussians.particles.gaussian_fill import fill_from_gaussians

            fill = fill_from_gaussians(avatar.cloud, s, min_opacity=fill_min_opacity)
            query = _GaussianShellQuery(fill, avatar.cloud.means[fill.used])
            interior = fill.interior.astype(np.float64)
        t_inside = time.perf_counter() - t0

        # Interior skinning: inverse-distance blend of the nearest surface Gaussians.
        means = avatar.cloud.means.astype(np.float64)
        kn = min(k_neighbors, len(means))
        dist, nbr = cKDTree(means).query(interior, k=kn, workers=-1)
        dist, nbr = dist.reshape(len(interior), kn), nbr.reshape(len(interior), kn)
        inv = 1.0 / np.maximum(dist, 1e-6)
        w = inv[:, :, None] * avatar.skin_weights[nbr].astype(np.float64)  # (I, kn, k)
        n_joints = len(avatar.rig)
        dense = dense_weights(avatar.skin_indices[nbr].reshape(len(interior), -1), w.reshape(len(interior), -1), n_joints)
        int_idx, int_w = topk_weights(dense, k_weights)

        bone_pos, bone_ids, report = _bone_particles(query, avatar.rig, bone_spacing_m, bone_radius_cap_m, min_bone_length_m)
        if bone_meshes is not None or bone_downsample != 1:  # default: the capsules exactly as before
            bone_pos, bone_ids, report = merge_bone_particles(
                query, avatar.rig, bone_pos, bone_ids, bone_meshes, bone_spacing_m, bone_downsample, device=device)
        bone_idx = np.zeros((len(bone_pos), k_weights), np.int32)
        bone_idx[:, 0] = bone_ids
        bone_w = np.zeros((len(bone_pos), k_weights), np.float32)
        bone_w[:, 0] = 1.0

        if avatar.skin_indices.shape[1] == k_weights:
            surf_idx, surf_w = avatar.skin_indices.astype(np.int32), avatar.skin_weights.astype(np.float32)
        else:
            surf_idx, surf_w = topk_weights(dense_weights(avatar.skin_indices, avatar.skin_weights, n_joints), k_weights)
        positions = np.concatenate([means, interior, bone_pos]).astype(np.float32)
        volumes = cell_volumes(positions, s, _mesh_inside_fraction(query, s) if mode == "mesh" else fill.inside_fraction)
    n_s, n_i, n_b = len(means), len(interior), len(bone_pos)
    kinds = np.concatenate(
        [np.full(n_s, ParticleKind.SURFACE), np.full(n_i, ParticleKind.INTERIOR), np.full(n_b, ParticleKind.BONE)]
    ).astype(np.int32)
    particles = AvatarParticles(
        positions=positions,
        volumes=volumes,
        kinds=kinds,
        bone_ids=np.concatenate([np.full(n_s + n_i, -1, np.int32), bone_ids.astype(np.int32)]),
        skin_indices=np.concatenate([surf_idx, int_idx, bone_idx]),
        skin_weights=np.concatenate([surf_w, int_w, bone_w]),
        visible=(kinds == ParticleKind.SURFACE) | ((kinds == ParticleKind.INTERIOR) & bool(render_interior)),
    )
    skipped = [name for name, c in report.items() if c == 0]
    logger.info(
        "filled avatar %r from its %s at %.4f m: %d surface + %d interior + %d bone = %d particles; volume %.4f m^3 "
        "(mesh %.4f m^3); inside test %.2f s, total %.2f s; bones without particles: %s",
        avatar.name, mode, s, n_s, n_i, n_b, len(positions), float(volumes.astype(np.float64).sum()),
        mesh_volume(avatar.mesh_vertices, avatar.mesh_faces) if has_mesh else float("nan"), t_inside, time.perf_counter() - t0, skipped or "none",
    )
    return particles
