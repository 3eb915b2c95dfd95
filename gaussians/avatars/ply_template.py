"""Avatars from a trained 3DGS PLY plus a skinned template mesh (e.g. Animatable-Gaussians + SMPL-X).

A trained Gaussian avatar has no skeleton of its own. A *template* supplies one: a mesh in the
same canonical space with per-vertex skinning weights and a rig. Each Gaussian takes the weights
of the nearest point on the template surface: the barycentric blend of that triangle's three
vertex weights, reduced to the top ``k``. Garments and hair that float a few centimetres off the
template get the weights of the body under them, which is what LBS-driven avatars do.

Template files, format version 1 (``write_template`` / ``read_template``):

* a single ``.npz`` (``allow_pickle=False``) with the rig keys of ``gaussians.avatars.rig_io``
  (``format_version``, ``joint_names (J,)``, ``parents (J,) int32``, ``rest_transforms (J, 4, 4)
  float32``, ``tails (J, 3) float32``) plus ``vertices (V, 3) float32 [m]``, ``faces (T, 3)
  int32`` and the per-vertex weights, either sparse ``skin_indices (V, k) int32`` +
  ``skin_weights (V, k) float32`` or dense ``weights (V, J) float32`` (rows sum to 1), and optionally
  ``canonical_pose (J, 4, 4) float32``: skinning transforms from the rig's rest pose to the pose the
  vertices are in (a fitted T / A / star / da pose; ``gaussians.avatars.template_fit`` writes it); or
* an avatar folder written by ``gaussians.save_avatar`` that has a ``mesh.npz`` (its rig and
  mesh are used; its Gaussians are ignored), e.g. a saved Anny or SMPL-X avatar.

The PLY must lie in the template's canonical frame (metres, y up, facing +z); if it does not, a
4x4 ``transform`` (rotation, uniform scale, translation) maps the PLY's frame into it. Higher SH
bands are rotated with the Gaussians, so view-dependent colour turns with them.
"""

from __future__ import annotations

import logging
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaussians.avatars.rig_io import RIG_FORMAT_VERSION, _check_version, _require, _save_npz_atomic
from gaussians.core.skinning import dense_weights, topk_weights
from gaussians.core.types import Avatar, GaussianCloud, Rig

__all__ = ["Template", "read_template", "write_template", "transfer_weights", "transform_cloud", "build_ply_avatar"]

logger = logging.getLogger(__name__)


@dataclass
class Template:
    """A skinned template mesh in canonical space.

    Attributes:
        rig: The skeleton (J joints).
        vertices: Mesh vertices [m], shape (V, 3), float32.
        faces: Triangles, shape (T, 3), int32.
        skin_indices: Per-vertex top-k joint indices, shape (V, k), int32.
        skin_weights: Matching weights (rows sum to 1), shape (V, k), float32.
        canonical_pose: Optional skinning transforms (J, 4, 4), float32, from the rig's rest pose to the
            pose the vertices (and the avatar's Gaussians) are in, e.g. a fitted star pose; None = the
            vertices are in the rest pose. Motions are made for the rest rig and played from this pose
            (``gaussians.avatars.canonical_pose``).
    """

    rig: Rig
    vertices: np.ndarray
    faces: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    canonical_pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = len(self.vertices)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"template vertices must have shape (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise ValueError(f"template faces must have shape (T, 3) with T > 0, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= v:
            raise ValueError(f"template faces must index vertices in [0, {v}), got range [{self.faces.min()}, {self.faces.max()}]")
        if self.skin_indices.shape != self.skin_weights.shape or self.skin_indices.shape[0] != v:
            raise ValueError(f"template skin_indices and skin_weights must both have shape ({v}, k), "
                             f"got {self.skin_indices.shape} and {self.skin_weights.shape}")
        if self.skin_indices.min() < 0 or self.skin_indices.max() >= len(self.rig):
            raise ValueError(f"template skin_indices must be in [0, {len(self.rig)}), "
                             f"got range [{self.skin_indices.min()}, {self.skin_indices.max()}]")
        if self.canonical_pose is not None:
            c = np.asarray(self.canonical_pose)
            if c.shape != (len(self.rig), 4, 4) or not np.all(np.isfinite(c)):
                raise ValueError(f"template canonical_pose must be finite with shape ({len(self.rig)}, 4, 4), got {c.shape}")


def write_template(path: str | os.PathLike, template: Template) -> Path:
    """Write a template ``.npz`` (format in the module docstring), atomically."""
    path = Path(path)
    r = template.rig
    _save_npz_atomic(
        path, format_version=np.int32(RIG_FORMAT_VERSION), joint_names=np.array(r.joint_names, dtype=np.str_),
        parents=r.parents.astype(np.int32), rest_transforms=r.rest_transforms.astype(np.float32),
        tails=r.tails.astype(np.float32), vertices=template.vertices.astype(np.float32),
        faces=template.faces.astype(np.int32), skin_indices=template.skin_indices.astype(np.int32),
        skin_weights=template.skin_weights.astype(np.float32),
        **({} if template.canonical_pose is None else {"canonical_pose": np.asarray(template.canonical_pose, np.float32)}))
    return path


def read_template(path: str | os.PathLike, k_weights: int = 4) -> Template:
    """Read a template: a template ``.npz`` or an avatar folder with ``mesh.npz`` (module docstring).

    Raises:
        ValueError: naming the file and the missing or malformed key.
    """
    path = Path(path)
    if path.is_dir():
        from gaussians.avatars.rig_io import load_avatar

        if not (path / "mesh.npz").is_file():
            raise ValueError(f"{path}: a template folder must contain mesh.npz (an avatar saved with a mesh), "
                             f"got {sorted(p.name for p in path.iterdir())}")
        av = load_avatar(path)
        return Template(av.rig, av.mesh_vertices, av.mesh_faces, av.mesh_skin_indices, av.mesh_skin_weights)
    if not path.is_file():
        raise ValueError(f"template {path} must be a template .npz or an avatar folder, got no such file")
    try:
        return _read_template_npz(path, k_weights)
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:  # truncated, or not an archive
        raise ValueError(f"template {path} must be a NumPy .npz archive: {e}") from None
    except (ValueError, TypeError, IndexError) as e:  # a malformed array met by the rig or the template
        if str(path) in str(e):
            raise
        raise ValueError(f"template {path}: {e}") from None


def _read_template_npz(path: Path, k_weights: int) -> Template:
    with np.load(path, allow_pickle=False) as data:
        _require(path, data, ["format_version", "joint_names", "parents", "rest_transforms", "tails", "vertices", "faces"])
        _check_version(path, data)
        rig = Rig([str(s) for s in data["joint_names"]], data["parents"].astype(np.int32),
                  data["rest_transforms"].astype(np.float32), data["tails"].astype(np.float32))
        vertices = data["vertices"].astype(np.float32)
        if "skin_indices" in data and "skin_weights" in data:
            idx, w = data["skin_indices"].astype(np.int32), data["skin_weights"].astype(np.float32)
        elif "weights" in data:
            dense = data["weights"].astype(np.float64)
            if dense.shape != (len(vertices), len(rig)):
                raise ValueError(f"{path}: key 'weights' must have shape ({len(vertices)}, {len(rig)}), got {dense.shape}")
            idx, w = topk_weights(dense, min(k_weights, len(rig)))
        else:
            raise ValueError(f"{path}: per-vertex weights must be given as 'skin_indices' + 'skin_weights' or as "
                             f"dense 'weights', got keys {sorted(data.keys())}")
        for name, arr in (("vertices", vertices), ("skin_weights", w)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{path}: key {name!r} must be finite, got a NaN/Inf at row {int(np.flatnonzero(~np.isfinite(arr).all(axis=-1))[0])}")
        canonical = data["canonical_pose"].astype(np.float32) if "canonical_pose" in data else None
        if canonical is not None and canonical.shape != (len(rig), 4, 4):
            raise ValueError(f"{path}: key 'canonical_pose' must have shape ({len(rig)}, 4, 4), got {canonical.shape}")
        return Template(rig, vertices, data["faces"].astype(np.int32), idx, w, canonical_pose=canonical)


def transfer_weights(
    points: np.ndarray, template: Template, k_weights: int = 4, device=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Skinning weights of points from the nearest point of the template surface.

    Args:
        points: Canonical positions [m], shape (P, 3).
        template: The skinned template.
        k_weights: Influences kept per point.
        device: Warp device of the nearest-point query (None = Warp's default).

    Returns:
        ``(skin_indices (P, k) int32, skin_weights (P, k) float32, distance (P,) float32 [m])``:
        the barycentric blend of the nearest triangle's vertex weights, top-k, renormalised.
    """
    from gaussians.particles.mesh_query import MeshQuery

    points = np.asarray(points, np.float64).reshape(-1, 3)
    query = MeshQuery(template.vertices, template.faces, device=device)
    face, bary, dist = query.closest_points(points)
    if np.any(face < 0):  # unreachable with the default max distance; kept as a guard
        raise ValueError(f"points must have a nearest template triangle, got none for point {int(np.flatnonzero(face < 0)[0])}")
    tri = template.faces[face]  # (P, 3)
    j = len(template.rig)
    k = template.skin_indices.shape[1]
    idx = template.skin_indices[tri].reshape(len(points), 3 * k)
    w = (bary.astype(np.float64)[:, :, None] * template.skin_weights[tri].astype(np.float64)).reshape(len(points), 3 * k)
    out_idx, out_w = topk_weights(dense_weights(idx, w, j), min(k_weights, j))
    return out_idx, out_w, dist


def _quat_from_rotation(r: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a proper rotation matrix (3, 3), float64."""
    from gaussians.core.geometry import quat_from_matrix

    return np.asarray(quat_from_matrix(r[None]), np.float64)[0]


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions, broadcasting, float64."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def transform_cloud(cloud: GaussianCloud, transform: np.ndarray) -> GaussianCloud:
    """Apply ``x' = s R x + t`` to a cloud: means, log-scales (+ log s), quaternions (R q) and SH.

    Args:
        cloud: The Gaussians.
        transform: 4x4 matrix whose 3x3 block is ``s R`` (R a proper rotation, s > 0 uniform).

    Raises:
        ValueError: for a non-uniform scale, a reflection, or a bottom row other than (0, 0, 0, 1).
    """
    from gaussians.core.sh_rotation import rotate_sh

    t = np.asarray(transform, np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"transform must be a finite 4x4 matrix, got shape {t.shape}")
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"transform's bottom row must be (0, 0, 0, 1), got {t[3].tolist()}")
    a = t[:3, :3]
    sv = np.linalg.svd(a, compute_uv=False)
    if sv.min() <= 0 or sv.max() / sv.min() > 1.0 + 1e-4 or np.linalg.det(a) <= 0:
        raise ValueError(f"transform's 3x3 block must be a rotation times a uniform scale > 0, got singular values "
                         f"{sv.tolist()} and determinant {np.linalg.det(a):.4g}")
    s = float(np.cbrt(np.linalg.det(a)))
    r = a / s
    u, _, vt = np.linalg.svd(r)
    r = u @ vt
    q = cloud.quats.astype(np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    quats = _quat_multiply(_quat_from_rotation(r)[None], q)
    sh = rotate_sh(cloud.sh, r) if cloud.sh.shape[1] > 1 else cloud.sh.copy()
    return GaussianCloud(
        means=(cloud.means.astype(np.float64) @ a.T + t[:3, 3]).astype(np.float32),
        log_scales=(cloud.log_scales + np.float32(np.log(s))).astype(np.float32),
        quats=quats.astype(np.float32), opacity_logits=cloud.opacity_logits.copy(), sh=sh.astype(np.float32))


def build_ply_avatar(
    ply_path: str | os.PathLike,
    template: Template | str | os.PathLike,
    transform: np.ndarray | None = None,
    k_weights: int = 4,
    warn_distance_m: float = 0.10,
    name: str | None = None,
) -> Avatar:
    """An avatar from a trained Gaussian PLY and a skinned template (module docstring).

    Args:
        ply_path: INRIA-layout 3DGS PLY (``gaussians.read_ply``).
        template: A ``Template`` or the path of a template file / avatar folder.
        transform: Optional 4x4 map from the PLY's frame into the template's canonical frame.
        k_weights: Influences kept per Gaussian.
        warn_distance_m: Gaussians farther than this from the template are counted in a warning
            (they still take the nearest weights).
        name: Avatar name (default: the PLY's file stem).

    Returns:
        The avatar: the PLY's Gaussians (transformed), the template's rig, transferred weights,
        and the template mesh with its vertex weights (``mesh_*``; used when filling from the mesh).
        A template with a ``canonical_pose`` gives the rig in that pose plus ``motion_rig`` /
        ``canonical_pose``, so motions made for the rest rig play from the Gaussians' pose.
    """
    from gaussians.core.ply import read_ply

    ply_path = Path(ply_path)
    tpl = template if isinstance(template, Template) else read_template(template, k_weights)
    cloud = read_ply(ply_path)
    if transform is not None:
        cloud = transform_cloud(cloud, np.asarray(transform, np.float64))
    idx, w, dist = transfer_weights(cloud.means, tpl, k_weights)
    far = int(np.sum(dist > warn_distance_m))
    if far:
        logger.warning("%s: %d of %d Gaussians are over %.2f m from the template (max %.3f m): is the PLY in the "
                       "template's canonical frame? (avatar.ply_transform)", ply_path, far, len(cloud), warn_distance_m,
                       float(dist.max()))
    logger.info("PLY avatar %s: %d Gaussians (SH degree %d), %d joints, template %d vertices; distance to the template "
                "median %.1f mm, 99%% %.1f mm", ply_path.name, len(cloud), cloud.sh_degree, len(tpl.rig), len(tpl.vertices),
                1e3 * float(np.median(dist)), 1e3 * float(np.percentile(dist, 99)))
    rig, motion_rig, canonical = tpl.rig, None, None
    if tpl.canonical_pose is not None:  # the Gaussians are in a fitted pose: motions play from it
        from gaussians.avatars.canonical_pose import posed_rig

        canonical = np.asarray(tpl.canonical_pose, np.float32)
        rig, motion_rig = posed_rig(tpl.rig, canonical), tpl.rig
    return Avatar(cloud=cloud, rig=rig, skin_indices=idx, skin_weights=w, mesh_vertices=tpl.vertices.astype(np.float32),
                  mesh_faces=tpl.faces.astype(np.int32), mesh_skin_indices=tpl.skin_indices.astype(np.int32),
                  mesh_skin_weights=tpl.skin_weights.astype(np.float32), name=name or ply_path.stem,
                  motion_rig=motion_rig, canonical_pose=canonical)
