"""OSSO-style bone meshes and voxel-grid downsampling of bone particles.

PIAvatar builds its bone particles from the per-bone meshes of an OSSO skeleton and thins that
cloud 10x with a voxel grid. This module reads such part meshes, fills them with lattice particles
and downsamples any bone cloud (mesh or capsule) per bone.

Layout of a bone-mesh input (``read_bone_meshes``), either

* a **folder** of one file per bone, ``<name>.glb|.gltf|.obj|.ply|.stl|.off``, the file stem being a
  rig joint name (or a key of ``joint_map``); all geometry of one file belongs to that bone; other
  files (README, ...) are ignored; or
* a **single** ``.glb``/``.gltf`` scene whose nodes (or, failing that, their geometries) are named
  after rig joints; each node's geometry is placed by its scene-graph transform.

Several files or nodes naming the same joint are merged into one part. Meshes are in metres in the
avatar's canonical frame (y up, feet at y = 0, facing +z); ``scale`` and a 4x4 ``transform`` map
other units or frames: ``x' = transform @ [scale * x, 1]``.

Filling (``bone_mesh_particles``): the centres of the lattice cells ``floor(x / spacing)`` inside each
part (generalised winding number, so small holes are tolerated). A cell centre inside several parts
goes to the part it is deepest in (largest distance to that part's surface; ties to the lower joint
index). A part left with fewer than 10 particles, or only collinear ones (a thin or small mesh), gets
points of its surface instead (its vertices and area-weighted samples, farthest-point sampled to 16),
so every bone keeps >= 10 non-collinear points for Kabsch; this is logged.

Downsampling (``voxel_downsample``): per bone, a voxel grid whose cell size is searched so that the
number of occupied voxels is the bone's count / factor; each voxel keeps its particle nearest the
centroid of the voxel's particles.

Imports only NumPy at module level; ``trimesh`` and ``warp`` are imported inside the functions.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gaussians.core.geometry import mesh_volume, triangle_areas
from gaussians.core.types import Rig

__all__ = ["MESH_SUFFIXES", "read_bone_meshes", "bone_mesh_particles", "voxel_downsample"]

logger = logging.getLogger(__name__)

#: File suffixes read from a bone-mesh folder.
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")

#: Fewest non-collinear particles a bone keeps (Kabsch needs 3; 10 keeps it well conditioned).
MIN_BONE_POINTS = 10

BoneMeshes = dict[int, tuple[np.ndarray, np.ndarray]]


# ------------------------------------------------------------------------------------------ reading


def _scene_parts(path: Path) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """``(node name, geometry name, world vertices (V, 3) float64, faces (T, 3) int64)`` of every
    triangle geometry of a mesh file, placed by its scene-graph transform."""
    import trimesh

    try:
        scene = trimesh.load(str(path), force="scene")
    except Exception as e:  # trimesh raises many types on unreadable files
        raise ValueError(f"bone mesh file {path} could not be read: {e}") from None
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            logger.warning("bone mesh file %s: node %r holds no triangles; ignored", path, node)
            continue
        v = np.asarray(geom.vertices, np.float64)
        v = v @ np.asarray(transform, np.float64)[:3, :3].T + np.asarray(transform, np.float64)[:3, 3]
        parts.append((str(node), str(geom_name), v, np.asarray(geom.faces, np.int64)))
    return parts


def read_bone_meshes(
    path: str | Path,
    rig: Rig,
    joint_map: dict[str, str] | None = None,
    scale: float = 1.0,
    transform: np.ndarray | None = None,
) -> BoneMeshes:
    """Read per-bone part meshes (layout in the module docstring).

    Args:
        path: A folder of ``<joint_name>.<suffix>`` files or one ``.glb``/``.gltf`` scene with named nodes.
        rig: The avatar's rig; every part must name one of its joints.
        joint_map: Optional mesh name -> rig joint name (names not in it are used as they are).
        scale: Factor applied to the vertices first (e.g. 0.01 for centimetres).
        transform: Optional 4x4 transform applied after ``scale`` (``x' = T @ [scale * x, 1]``).

    Returns:
        ``{joint index: (vertices [m] (V, 3) float32, faces (T, 3) int32)}`` sorted by joint index.

    Raises:
        ValueError: The path does not exist or holds no meshes; a name is not a rig joint (all such
            names are listed, with the rig's joints); a bad ``scale`` or ``transform``.
    """
    path = Path(path)
    joint_map = dict(joint_map or {})
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale}")
    T = np.eye(4) if transform is None else np.asarray(transform, np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"transform must be a finite 4x4 matrix, got shape {T.shape}")
    bad_targets = sorted({v for v in joint_map.values() if v not in rig.joint_names})
    if bad_targets:
        raise ValueError(f"joint_map: targets {bad_targets} are not rig joints; joints are {rig.joint_names}")

    if path.is_dir():
        files = sorted(f for f in path.iterdir() if f.is_file() and not f.name.startswith(".")
                       and f.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise ValueError(f"bone mesh folder {path} holds no mesh files ({', '.join(MESH_SUFFIXES)})")
        named = [(f.stem, None, v, fc) for f in files for _, _, v, fc in _scene_parts(f)]
    elif path.is_file():
        if path.suffix.lower() not in (".glb", ".gltf"):
            raise ValueError(f"bone mesh file {path} must be a .glb/.gltf scene with named nodes "
                             f"(or give a folder of per-bone files), got suffix {path.suffix!r}")
        named = [(node, geom, v, fc) for node, geom, v, fc in _scene_parts(path)]
        if not named:
            raise ValueError(f"bone mesh scene {path} holds no triangle meshes")
    else:
        raise ValueError(f"bone mesh path {path} does not exist")

    joints = {name: j for j, name in enumerate(rig.joint_names)}
    verts: dict[int, list[np.ndarray]] = {}
    faces: dict[int, list[np.ndarray]] = {}
    unknown = []
    for name, geom, v, f in named:
        target = next((joint_map.get(n, n) for n in (name, geom) if n is not None and joint_map.get(n, n) in joints), None)
        if target is None:
            unknown.append(name if geom in (None, name) else f"{name} (geometry {geom})")
            continue
        j = joints[target]
        offset = sum(len(x) for x in verts.get(j, []))
        verts.setdefault(j, []).append(v)
        faces.setdefault(j, []).append(f + offset)
    if unknown:
        raise ValueError(f"bone meshes in {path}: names {sorted(unknown)} are not rig joints (nor joint_map keys); "
                         f"joints are {rig.joint_names}")
    out: BoneMeshes = {}
    for j in sorted(verts):
        v = np.concatenate(verts[j]) * scale
        v = v @ T[:3, :3].T + T[:3, 3]
        out[j] = (v.astype(np.float32), np.concatenate(faces[j]).astype(np.int32))
    logger.info("read %d bone meshes from %s: %s", len(out), path,
                ", ".join(f"{rig.joint_names[j]} ({len(f)} tris)" for j, (_, f) in out.items()))
    return out


# ------------------------------------------------------------------------------------------ filling


def _non_collinear(points: np.ndarray) -> bool:
    """Whether the points span at least a plane (second singular value of the centred set > 1e-6 of the first)."""
    if len(points) < 3:
        return False
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return bool(sv[0] > 0 and sv[1] > 1e-6 * sv[0])


def _farthest_points(candidates: np.ndarray, count: int, chosen: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``count`` candidates picked by farthest-point sampling (after the already ``chosen``
    indices; starting from the candidate farthest from the centroid when none are)."""
    n = len(candidates)
    picked = [] if chosen is None else [int(i) for i in chosen]
    d = np.full(n, np.inf)
    if not picked:
        picked.append(int(np.argmax(np.linalg.norm(candidates - candidates.mean(axis=0), axis=1))))
    for i in picked:
        d = np.minimum(d, np.linalg.norm(candidates - candidates[i], axis=1))
    while len(picked) < min(count, n):
        i = int(np.argmax(d))
        if d[i] <= 0:
            break  # only duplicates of picked points left
        picked.append(i)
        d = np.minimum(d, np.linalg.norm(candidates - candidates[i], axis=1))
    return np.asarray(picked, np.int64)


def _surface_points(vertices: np.ndarray, faces: np.ndarray, count: int = 16) -> np.ndarray:
    """``count`` well-spread surface points (vertices + area-weighted samples, seed 0), (count, 3) float64."""
    v = np.asarray(vertices, np.float64)
    area = triangle_areas(v, faces)
    rng = np.random.default_rng(0)
    cand = [v]
    if area.sum() > 0:
        k = 64 * count
        tri = v[faces[rng.choice(len(faces), k, p=area / area.sum())]]
        r1, r2 = np.sqrt(rng.random(k)), rng.random(k)
        cand.append((1 - r1)[:, None] * tri[:, 0] + (r1 * (1 - r2))[:, None] * tri[:, 1] + (r1 * r2)[:, None] * tri[:, 2])
    cand = np.concatenate(cand)
    return cand[_farthest_points(cand, count)]


def bone_mesh_particles(
    meshes: BoneMeshes, spacing_m: float, device=None, min_points: int = MIN_BONE_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Lattice particles inside per-bone meshes (rules in the module docstring).

    Args:
        meshes: ``{joint index: (vertices [m] (V, 3), faces (T, 3))}``, e.g. from ``read_bone_meshes``.
            Inward-oriented parts (negative enclosed volume) are flipped.
        spacing_m: Lattice step [m]; particles are the centres of the cells ``floor(x / spacing_m)``.
        device: Warp device of the inside queries (None = Warp's default).
        min_points: Fewest particles per bone before the surface fallback.

    Returns:
        Positions [m] (B, 3) float32 and joint ids (B,) int32, grouped by joint in increasing order.
    """
    import warp as wp

    from gaussians.particles.mesh_query import MeshQuery

    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be a positive number of metres, got {spacing_m}")
    s = float(spacing_m)
    cells, ids, depth = [], [], []
    parts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    with wp.ScopedDevice(device):
        for j in sorted(meshes):
            v, f = (np.asarray(a) for a in meshes[j])
            if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
                raise ValueError(f"bone mesh of joint {j} must be vertices (V, 3) and faces (T, 3) with T > 0, "
                                 f"got {v.shape} and {f.shape}")
            if f.min() < 0 or f.max() >= len(v):
                raise ValueError(f"bone mesh of joint {j}: face indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
            if mesh_volume(v, f) < 0:  # inward normals: flip so the winding number is +1 inside
                f = f[:, ::-1]
            parts[j] = (v, f)
            lo = np.floor(v.min(axis=0) / s).astype(np.int64)
            hi = np.floor(v.max(axis=0) / s).astype(np.int64)
            n_cells = int(np.prod(hi - lo + 1))
            if n_cells > 2e7:
                raise ValueError(f"spacing_m must give at most 2e7 lattice cells per bone mesh, got {n_cells:.3g} "
                                 f"for joint {j} at {s} m")
            c = np.stack(np.meshgrid(*[np.arange(lo[d], hi[d] + 1) for d in range(3)], indexing="ij"), -1).reshape(-1, 3)
            centers = (c + 0.5) * s
            query = MeshQuery(v, f)
            inside = query.inside(centers, band=2.5 * s)
            cells.append(c[inside])
            ids.append(np.full(int(inside.sum()), j, np.int32))
            depth.append(query.unsigned_distance(centers[inside]).astype(np.float64))
    if not parts:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int32)
    cells, ids, depth = np.concatenate(cells), np.concatenate(ids), np.concatenate(depth)
    # Overlaps: sort deepest first (ties: lower joint), keep each cell's first occurrence.
    order = np.lexsort((ids, -depth))
    cells, ids = cells[order], ids[order]
    _, first = np.unique(cells, axis=0, return_index=True)
    cells, ids = cells[first], ids[first]
    pos_out, id_out = [], []
    for j, (v, f) in parts.items():
        pos = (cells[ids == j] + 0.5) * s
        if len(pos) < min_points or not _non_collinear(pos):
            surf = _surface_points(v, f, max(16, min_points))
            logger.info("bone mesh of joint %d: %d lattice particles at %.4f m (thin or small); using %d surface "
                        "points as well", j, len(pos), s, len(surf))
            pos = np.concatenate([pos, surf])
            if not _non_collinear(pos):
                raise ValueError(f"bone mesh of joint {j} is degenerate: its points are collinear")
        pos_out.append(pos)
        id_out.append(np.full(len(pos), j, np.int32))
    return np.concatenate(pos_out).astype(np.float32), np.concatenate(id_out)


# ------------------------------------------------------------------------------------- downsampling


def _voxel_keys(points: np.ndarray, h: float) -> np.ndarray:
    """One int64 key per point of its voxel ``floor((x - min) / h)``."""
    k = np.floor((points - points.min(axis=0)) / h).astype(np.int64)
    m = k.max(axis=0) + 1
    return (k[:, 0] * m[1] + k[:, 1]) * m[2] + k[:, 2]


def _downsample_one(points: np.ndarray, factor: int, min_keep: int) -> np.ndarray:
    """Kept indices of one bone's points (see ``voxel_downsample``)."""
    n = len(points)
    target = max(min_keep, int(round(n / factor)))
    if n <= target:
        return np.arange(n)
    extent = float(np.ptp(points, axis=0).max())
    if extent <= 0:
        return np.arange(min(n, target))
    # Occupied voxels fall (roughly monotonically) with the cell size: bisect log(h) toward the target.
    lo, hi = np.log(extent / 2.0**18), np.log(2.0 * extent)
    best_h, best_err = np.exp(hi), np.inf
    for _ in range(40):
        h = np.exp(0.5 * (lo + hi))
        count = len(np.unique(_voxel_keys(points, h)))
        if abs(count - target) < best_err:
            best_h, best_err = h, abs(count - target)
        if count == target:
            break
        lo, hi = (np.log(h), hi) if count > target else (lo, np.log(h))
    _, inv, counts = np.unique(_voxel_keys(points, best_h), return_inverse=True, return_counts=True)
    inv = inv.ravel()
    centroid = np.stack([np.bincount(inv, points[:, d]) for d in range(3)], axis=1) / counts[:, None]
    dist = np.linalg.norm(points - centroid[inv], axis=1)
    order = np.lexsort((np.arange(n), dist, inv))  # per voxel: nearest its centroid, then lowest index
    first = np.ones(n, bool)
    first[1:] = inv[order][1:] != inv[order][:-1]
    keep = order[first]
    if len(keep) < min_keep or not _non_collinear(points[keep]):
        keep = _farthest_points(points, max(min_keep, len(keep) + 3), chosen=keep)
    return np.sort(keep)


def voxel_downsample(points: np.ndarray, bone_ids: np.ndarray, factor: int, min_per_bone: int = MIN_BONE_POINTS) -> np.ndarray:
    """Thin each bone's particles about ``factor``-fold with a voxel grid.

    Per bone, the voxel size (grid anchored at the bone's lowest corner) is bisected so that the
    number of occupied voxels is ``max(min_per_bone, round(count / factor))``; each voxel keeps its
    particle nearest the centroid of the voxel's particles. A bone with at most ``min_per_bone``
    particles keeps them all; a result with fewer than ``min_per_bone`` or only collinear points is
    topped up by farthest-point sampling.

    Args:
        points: Particle positions [m], shape (P, 3).
        bone_ids: Bone (joint) index per particle, shape (P,), integer.
        factor: Downsampling factor, an integer >= 1 (1 keeps everything).
        min_per_bone: Fewest particles a bone keeps (when it has that many).

    Returns:
        Indices of the kept particles into ``points``, increasing, shape (K,), int64.
    """
    if isinstance(factor, bool) or not isinstance(factor, (int, np.integer)) or factor < 1:
        raise ValueError(f"factor must be an integer >= 1, got {factor!r}")
    points = np.asarray(points, np.float64)
    bone_ids = np.asarray(bone_ids)
    if points.ndim != 2 or points.shape[1] != 3 or bone_ids.shape != (len(points),):
        raise ValueError(f"points must have shape (P, 3) and bone_ids (P,), got {points.shape} and {bone_ids.shape}")
    if factor == 1:
        return np.arange(len(points), dtype=np.int64)
    keep = []
    for j in np.unique(bone_ids):  # one bone at a time (tens of bones)
        idx = np.flatnonzero(bone_ids == j)
        keep.append(idx[_downsample_one(points[idx], int(factor), min_per_bone)])
    return np.sort(np.concatenate(keep)).astype(np.int64) if keep else np.zeros(0, np.int64)


# ------------------------------------------------------------------------- fill_avatar integration


def merge_bone_particles(
    body_query,
    rig: Rig,
    capsule_pos: np.ndarray,
    capsule_ids: np.ndarray,
    meshes: BoneMeshes | None,
    spacing_m: float,
    downsample: int,
    device=None,
) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """The bone particles of ``fill_avatar``: mesh particles for the bones the meshes cover, capsule
    particles for the others, then ``voxel_downsample`` by ``downsample``.

    Mesh particles outside the body mesh (``body_query``, a ``MeshQuery``) are dropped; a bone that
    keeps fewer than ``MIN_BONE_POINTS`` of them (or only collinear ones) falls back to its capsule.

    Returns:
        Positions (B, 3) float64, joint ids (B,) int32 grouped by joint, and the count per joint name.
    """
    if isinstance(downsample, bool) or not isinstance(downsample, (int, np.integer)) or downsample < 1:
        raise ValueError(f"bone_downsample must be an integer >= 1, got {downsample!r}")
    pos, ids = np.asarray(capsule_pos, np.float64).reshape(-1, 3), np.asarray(capsule_ids, np.int32)
    if meshes:
        bad = [j for j in meshes if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < len(rig)]
        if bad:
            raise ValueError(f"bone_meshes keys must be joint indices in [0, {len(rig)}), got {bad}")
        mpos, mids = bone_mesh_particles(meshes, spacing_m, device=device)
        inside = body_query.winding_inside(mpos)
        covered = []
        kept_pos, kept_ids = [], []
        for j in sorted(meshes):
            p = mpos[(mids == j) & inside].astype(np.float64)
            n_out = int(np.sum((mids == j) & ~inside))
            if len(p) < MIN_BONE_POINTS or not _non_collinear(p):
                logger.warning("bone mesh %s: only %d particles inside the body (%d outside); using its capsule",
                               rig.joint_names[j], len(p), n_out)
                continue
            if n_out:
                logger.info("bone mesh %s: %d particles outside the body dropped", rig.joint_names[j], n_out)
            covered.append(j)
            kept_pos.append(p)
            kept_ids.append(np.full(len(p), j, np.int32))
        capsule = ~np.isin(ids, covered)
        pos = np.concatenate([pos[capsule], *kept_pos])
        ids = np.concatenate([ids[capsule], *kept_ids])
        order = np.argsort(ids, kind="stable")
        pos, ids = pos[order], ids[order]
        capsule_names = sorted({rig.joint_names[j] for j in ids[np.isin(ids, covered, invert=True)]})
        logger.info("bone particles: meshes for %d bones (%s), capsules for %d (%s)", len(covered),
                    ", ".join(rig.joint_names[j] for j in covered), len(capsule_names), ", ".join(capsule_names) or "none")
    if downsample > 1:
        n0 = len(pos)
        keep = voxel_downsample(pos, ids, int(downsample))
        pos, ids = pos[keep], ids[keep]
        logger.info("bone particles voxel-downsampled %dx: %d -> %d", downsample, n0, len(pos))
    counts = np.bincount(ids, minlength=len(rig)) if len(ids) else np.zeros(len(rig), np.int64)
    return pos, ids, {name: int(counts[j]) for j, name in enumerate(rig.joint_names)}
