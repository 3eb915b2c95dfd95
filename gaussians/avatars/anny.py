"""A Gaussian avatar from the Anny parametric body model (rest A-pose, default or given phenotype).

World orientation: Anny is z up and faces -y (toes and nose point to -y). Our world is y up and the
avatar faces +z, so a point maps as ``(x, y, z)_anny -> (x, z, -y)`` (a rotation of -90 degrees
about x, ``ANNY_TO_WORLD``), then it is translated so the lowest vertex is at ``y = 0`` and the
Hips head is above ``x = z = 0``. The avatar's left side (Anny's ``Left*`` bones) is at +x.

``torch`` and ``anny`` are imported inside ``build_anny_avatar`` (Anny's first construction on a
fresh machine takes minutes and fills ``~/.cache/anny``; later ones about a second). Nothing is
downloaded: only the assets shipped in the package are used.
"""

from __future__ import annotations

import functools
import logging
import time
from pathlib import Path

import numpy as np

from gaussians.avatars._appearance import GARMENT_NAMES, avatar_colors, visible_face_mask
from gaussians.core.geometry import mesh_volume, orthonormalize
from gaussians.core.skinning import dense_weights, topk_weights
from gaussians.core.types import Avatar, Rig
from gaussians.particles.sampling import sample_surface, surface_gaussians

__all__ = ["build_anny_avatar", "cached_anny_avatar", "anny_rig", "ANNY_TO_WORLD"]

logger = logging.getLogger(__name__)

#: Rotation taking Anny's z-up, -y-facing coordinates to our y-up, +z-facing world.
ANNY_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_MODELS: dict[str, object] = {}


def _anny_model(rig: str):
    """One Anny model per rig and process (construction is the slow part)."""
    if rig not in _MODELS:
        import anny

        t0 = time.perf_counter()
        _MODELS[rig] = anny.Anny(rig=rig)
        logger.info("built anny.Anny(rig=%r) in %.1f s", rig, time.perf_counter() - t0)
    return _MODELS[rig]


def _triangles(faces: np.ndarray) -> np.ndarray:
    """Triangles from (F, 3) triangles or (F, 4) quads (split along a fixed diagonal)."""
    if faces.ndim != 2 or faces.shape[1] not in (3, 4):
        raise ValueError(f"Anny faces must have shape (F, 3) or (F, 4), got {faces.shape}")
    if faces.shape[1] == 3:
        return faces
    tris = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    return tris[np.all(tris >= 0, axis=1) & (tris[:, 1] != tris[:, 2])]


def _boundary_edge_count(faces: np.ndarray) -> int:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int(np.sum(counts != 2))


def anny_rig(names, parents, rest_bone_poses, heads, tails) -> Rig:
    """A ``Rig`` in our world from Anny's rest bone poses (J, 4, 4; their frames in Anny's z-up axes)
    and the bone heads and tails already in our world [m] (J, 3)."""
    rest = np.tile(np.eye(4), (len(names), 1, 1))
    rest[:, :3, :3] = orthonormalize(ANNY_TO_WORLD @ np.asarray(rest_bone_poses, np.float64)[:, :3, :3])
    rest[:, :3, 3] = heads
    return Rig(joint_names=list(names), parents=np.asarray([int(p) for p in parents], np.int32),
               rest_transforms=rest.astype(np.float32), tails=np.asarray(tails, np.float32))


def build_anny_avatar(
    num_gaussians: int = 15000,
    rig: str = "cmu_mb",
    phenotype: dict[str, float] | None = None,
    seed: int = 0,
    outfit: bool = True,
    k_weights: int = 4,
    name: str = "anny",
) -> Avatar:
    """Build a canonical Gaussian avatar from Anny's rest mesh.

    Args:
        num_gaussians: Number of surface Gaussians N (area-weighted, evenly spread).
        rig: Anny rig name (``"cmu_mb"``: 31 CMU-named bones).
        phenotype: Anny phenotype values in [0, 1] (``gender``, ``age``, ``muscle``, ``weight``,
            ``height``, ``proportions``); Anny's default (all 0.5) when None.
        seed: Seed of the surface sampling and colour noise.
        outfit: Dress the avatar in a T-shirt, shorts, shoes and a hair cap (colours only).
        k_weights: Skinning influences kept per Gaussian / vertex.
        name: Avatar name.

    Returns:
        The avatar: N flat surface Gaussians (SH degree 0, opacity 0.95), the rig (joint frames and
        tails in our world), top-k skinning weights, and the closed rest mesh with per-vertex
        top-k weights, all canonical (y up, feet at y = 0, facing +z).
    """
    import torch

    if num_gaussians < 100:
        raise ValueError(f"num_gaussians must be >= 100, got {num_gaussians}")
    model = _anny_model(rig)
    t0 = time.perf_counter()
    nb = len(model.bone_labels)
    with torch.no_grad():
        eye = torch.eye(4, dtype=model.dtype)[None, None].repeat(1, nb, 1, 1)
        out = model(pose_parameters=eye, phenotype_kwargs=phenotype)
    verts_a = out["rest_vertices"][0].double().cpu().numpy()
    poses_a = out["rest_bone_poses"][0].double().cpu().numpy()
    tails_a = out["rest_bone_tails"][0].double().cpu().numpy()
    faces = _triangles(model.faces.cpu().numpy().astype(np.int64))

    # Anny frame -> our world.
    verts = verts_a @ ANNY_TO_WORLD.T
    heads = poses_a[:, :3, 3] @ ANNY_TO_WORLD.T
    tails = tails_a @ ANNY_TO_WORLD.T
    names = [str(s) for s in model.bone_labels]
    hips = names.index("Hips") if "Hips" in names else 0
    offset = np.array([-heads[hips, 0], -verts[:, 1].min(), -heads[hips, 2]])
    verts += offset
    heads += offset
    tails += offset
    rig_out = anny_rig(names, model.bone_parents, poses_a, heads, tails)

    if mesh_volume(verts, faces) < 0:
        faces = faces[:, [0, 2, 1]]
    open_edges = _boundary_edge_count(faces)
    if open_edges:
        logger.warning("Anny mesh is not closed: %d edges are not shared by exactly two triangles", open_edges)

    # Skinning weights: per-vertex dense -> barycentric per Gaussian -> top-k.
    vdense = dense_weights(model.vertex_bone_indices.cpu().numpy().astype(np.int64), model.vertex_bone_weights.double().cpu().numpy(), nb)
    mesh_idx, mesh_w = topk_weights(vdense, k_weights)
    import anny

    data_dir = Path(anny.__file__).parent / "data"
    uv = model.texture_coordinates.double().cpu().numpy()
    fuv = model.face_texture_coordinate_indices.cpu().numpy().astype(np.int64)
    has_uv = fuv.shape == faces.shape
    # Hidden inner surfaces (mouth / eye cavities, tongue) get no Gaussians; they stay in the mesh.
    visible = visible_face_mask(uv[fuv].mean(axis=1), data_dir) if has_uv else None
    samples = sample_surface(verts, faces, num_gaussians, seed=seed, face_mask=visible)
    tri = faces[samples.face_ids]
    gdense = np.einsum("nk,nkj->nj", samples.barycentrics, vdense[tri])
    skin_idx, skin_w = topk_weights(gdense, k_weights)

    if has_uv:
        g_uv = np.einsum("nk,nkd->nd", samples.barycentrics, uv[fuv[samples.face_ids]])
    else:  # faces were triangulated here; no matching UVs
        g_uv = np.zeros((num_gaussians, 2))
    garments = np.zeros(num_gaussians, np.int32)
    rgb = avatar_colors(samples.points, g_uv, np.argmax(gdense, axis=1), rig_out, data_dir, outfit=outfit, seed=seed,
                        segments_out=garments)
    cloud = surface_gaussians(samples.points, samples.normals, samples.spacing, rgb)
    avatar = Avatar(
        cloud=cloud,
        rig=rig_out,
        skin_indices=skin_idx,
        skin_weights=skin_w,
        mesh_vertices=verts.astype(np.float32),
        mesh_faces=faces.astype(np.int32),
        mesh_skin_indices=mesh_idx,
        mesh_skin_weights=mesh_w,
        name=name,
        garments=garments,
        garment_names=GARMENT_NAMES,
    )
    logger.info(
        "Anny avatar %r: %d Gaussians (median spacing %.1f mm), %d vertices, %d triangles, height %.3f m, volume %.4f m^3, in %.2f s",
        name, num_gaussians, 1e3 * float(np.median(samples.spacing)), len(verts), len(faces),
        float(verts[:, 1].max()), mesh_volume(verts, faces), time.perf_counter() - t0,
    )
    return avatar


@functools.lru_cache(maxsize=2)
def cached_anny_avatar(num_gaussians: int = 15000, seed: int = 0) -> Avatar:
    """``build_anny_avatar(num_gaussians, seed=seed)`` with the default phenotype and rig, built
    once per process (tests, scripts). The same object is returned every time: do not modify it."""
    return build_anny_avatar(num_gaussians=num_gaussians, seed=seed)
