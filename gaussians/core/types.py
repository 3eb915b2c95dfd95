"""Small explicit data types shared by every stage.

Conventions (everywhere in piavatar):

* World frame: metres, seconds, **y up**, ground plane at ``y = 0``. A canonical
  avatar stands on the ground (feet at ``y = 0``), pelvis above the origin, facing ``+z``.
* Transforms are 4x4 float32 matrices acting on column vectors: ``x' = T @ [x, 1]``.
* A *pose* is given as per-joint **skinning transforms** ``S`` of shape ``(J, 4, 4)``: they map a
  canonical (rest) point rigidly attached to joint ``j`` to its posed position. Linear blend
  skinning is ``x = sum_k w_k S[idx_k] @ [x_canonical, 1]``. The posed global joint frame is
  ``S[j] @ rig.rest_transforms[j]``. The identity pose is ``S = I`` for every joint.
* Quaternions are ``(w, x, y, z)``.
* Arrays are NumPy; float32 unless stated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GaussianCloud", "Rig", "Avatar", "ParticleKind", "AvatarParticles", "SH_C0"]

#: Zeroth-order real spherical-harmonics constant: colour = 0.5 + SH_C0 * f_dc.
SH_C0 = 0.28209479177387814


def _check(name: str, array: np.ndarray, shape: tuple, dtype) -> None:
    """Raise ``ValueError`` unless ``array`` has ``shape`` (``-1`` = any) and ``dtype``."""
    if not isinstance(array, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(array).__name__}")
    if array.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, array.shape)):
        raise ValueError(f"{name} must have shape {shape} (-1 = any), got {array.shape}")
    if array.dtype != dtype:
        raise ValueError(f"{name} must have dtype {np.dtype(dtype).name}, got {array.dtype.name}")


@dataclass
class GaussianCloud:
    """A 3D Gaussian splat cloud in the stored (pre-activation) form of the INRIA 3DGS PLY.

    Keeping the stored form makes PLY write -> read exact.

    Attributes:
        means: Centres [m], shape (N, 3), float32.
        log_scales: Natural log of the per-axis standard deviations [log m], shape (N, 3), float32.
        quats: Rotations as (w, x, y, z), not necessarily normalised, shape (N, 4), float32.
        opacity_logits: Opacity before the sigmoid, shape (N,), float32.
        sh: Spherical-harmonics colour coefficients, shape (N, K, 3), float32, with
            K = (degree + 1)**2; ``sh[:, 0]`` is the DC term (``f_dc``), ``sh[:, 1:]`` the rest in
            the standard band order.
    """

    means: np.ndarray
    log_scales: np.ndarray
    quats: np.ndarray
    opacity_logits: np.ndarray
    sh: np.ndarray

    def __post_init__(self) -> None:
        n = self.means.shape[0] if isinstance(self.means, np.ndarray) else -1
        _check("means", self.means, (-1, 3), np.float32)
        _check("log_scales", self.log_scales, (n, 3), np.float32)
        _check("quats", self.quats, (n, 4), np.float32)
        _check("opacity_logits", self.opacity_logits, (n,), np.float32)
        _check("sh", self.sh, (n, -1, 3), np.float32)
        if self.sh.shape[1] not in (1, 4, 9, 16):
            raise ValueError(f"sh must have 1, 4, 9 or 16 coefficients per channel, got {self.sh.shape[1]}")

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh_degree(self) -> int:
        return int(round(np.sqrt(self.sh.shape[1]))) - 1

    @property
    def scales(self) -> np.ndarray:
        """Per-axis standard deviations [m], shape (N, 3)."""
        return np.exp(self.log_scales).astype(np.float32)

    @property
    def opacities(self) -> np.ndarray:
        """Opacity in (0, 1), shape (N,)."""
        return (1.0 / (1.0 + np.exp(-self.opacity_logits.astype(np.float64)))).astype(np.float32)

    @property
    def rotations(self) -> np.ndarray:
        """Rotation matrices of the normalised quaternions, shape (N, 3, 3)."""
        q = self.quats.astype(np.float64)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        w, x, y, z = q.T
        r = np.stack(
            [
                1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
            ],
            axis=1,
        ).reshape(-1, 3, 3)
        return r.astype(np.float32)

    def covariances(self) -> np.ndarray:
        """World covariances ``R diag(s^2) R^T`` [m^2], shape (N, 3, 3)."""
        r = self.rotations.astype(np.float64)
        s2 = np.exp(2.0 * self.log_scales.astype(np.float64))
        return np.einsum("nij,nj,nkj->nik", r, s2, r).astype(np.float32)

    def base_colors(self) -> np.ndarray:
        """View-independent colour ``0.5 + SH_C0 * f_dc`` clamped at 0, shape (N, 3)."""
        return np.maximum(0.5 + SH_C0 * self.sh[:, 0], 0.0).astype(np.float32)

    def subset(self, index: np.ndarray) -> "GaussianCloud":
        return GaussianCloud(
            self.means[index], self.log_scales[index], self.quats[index],
            self.opacity_logits[index], self.sh[index],
        )

    @staticmethod
    def concatenate(clouds: list["GaussianCloud"]) -> "GaussianCloud":
        """Concatenate clouds; SH are zero-padded to the highest degree present."""
        k = max(c.sh.shape[1] for c in clouds)
        sh = [np.concatenate([c.sh, np.zeros((len(c), k - c.sh.shape[1], 3), np.float32)], 1) for c in clouds]
        return GaussianCloud(
            np.concatenate([c.means for c in clouds]),
            np.concatenate([c.log_scales for c in clouds]),
            np.concatenate([c.quats for c in clouds]),
            np.concatenate([c.opacity_logits for c in clouds]),
            np.concatenate(sh),
        )


@dataclass
class Rig:
    """A skeleton in canonical (rest) space.

    Attributes:
        joint_names: Joint (bone) names, length J.
        parents: Parent index per joint, -1 for the root, shape (J,), int32. Parents come before
            their children (topological order).
        rest_transforms: Global joint frames at rest [m], shape (J, 4, 4), float32. Column 3 is the
            joint's head (pivot) position.
        tails: Bone tail positions at rest [m], shape (J, 3), float32 (the head of the child the bone
            points to, or a point along the bone for leaves).
    """

    joint_names: list[str]
    parents: np.ndarray
    rest_transforms: np.ndarray
    tails: np.ndarray

    def __post_init__(self) -> None:
        j = len(self.joint_names)
        _check("parents", self.parents, (j,), np.int32)
        _check("rest_transforms", self.rest_transforms, (j, 4, 4), np.float32)
        _check("tails", self.tails, (j, 3), np.float32)
        for i, p in enumerate(self.parents):
            if not (-1 <= p < i):
                raise ValueError(f"parents[{i}] must be -1 or a joint before {i}, got {p}")

    def __len__(self) -> int:
        return len(self.joint_names)

    @property
    def heads(self) -> np.ndarray:
        """Joint head (pivot) positions at rest [m], shape (J, 3)."""
        return self.rest_transforms[:, :3, 3].copy()

    def index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ValueError(f"joint {name!r} is not in the rig; joints are {self.joint_names}") from None


@dataclass
class Avatar:
    """A Gaussian avatar in canonical space: Gaussians + rig + per-Gaussian skinning weights.

    Attributes:
        cloud: The surface Gaussians, N of them.
        rig: The skeleton.
        skin_indices: Top-k joint indices per Gaussian, shape (N, k), int32.
        skin_weights: Matching weights (rows sum to 1), shape (N, k), float32.
        mesh_vertices: Optional closed body mesh in canonical space [m], shape (V, 3), float32
            (used for interior filling); None when the avatar has no mesh.
        mesh_faces: Triangles of that mesh, shape (T, 3), int32, or None.
        mesh_skin_indices: Per-vertex top-k joint indices, shape (V, k), int32, or None.
        mesh_skin_weights: Per-vertex weights, shape (V, k), float32, or None.
        name: A short name for logs and outputs.
        garments: Optional garment label per Gaussian, shape (N,), int32, indexing
            ``garment_names`` (0 = none); e.g. Anny's outfit (shirt, shorts, shoes, hair).
        garment_names: Names of the garment labels.
        motion_rig: The rig motions are made for, in its rest pose, when the Gaussians are in another
            (canonical) pose; None = ``rig`` itself. ``rig`` is then this rig moved by ``canonical_pose``.
        canonical_pose: Skinning transforms (J, 4, 4), float32, from ``motion_rig``'s rest pose to the
            canonical pose of the Gaussians; a motion ``S(t)`` of ``motion_rig`` plays as ``S(t) C^-1``.
    """

    cloud: GaussianCloud
    rig: Rig
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    mesh_vertices: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    mesh_skin_indices: np.ndarray | None = None
    mesh_skin_weights: np.ndarray | None = None
    name: str = "avatar"
    garments: np.ndarray | None = None
    garment_names: tuple[str, ...] = ()
    motion_rig: Rig | None = None
    canonical_pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.cloud)
        if (self.motion_rig is None) != (self.canonical_pose is None):
            raise ValueError("motion_rig and canonical_pose must be given together")
        if self.canonical_pose is not None:
            _check("canonical_pose", self.canonical_pose, (len(self.rig), 4, 4), np.float32)
            if self.motion_rig.joint_names != self.rig.joint_names:
                raise ValueError("motion_rig must have the joints of rig, in the same order")
        if self.garments is not None:
            _check("garments", self.garments, (n,), np.int32)
            if len(self.garments) and (self.garments.min() < 0 or self.garments.max() >= len(self.garment_names)):
                raise ValueError(f"garments must index garment_names {self.garment_names}, got range "
                                 f"[{self.garments.min()}, {self.garments.max()}]")
        _check("skin_indices", self.skin_indices, (n, -1), np.int32)
        _check("skin_weights", self.skin_weights, (n, self.skin_indices.shape[1]), np.float32)


class ParticleKind:
    """Integer tags of avatar simulation particles."""

    SURFACE = 0  #: a surface Gaussian (rendered)
    INTERIOR = 1  #: interior filling (not rendered)
    BONE = 2  #: a bone particle, used for Kabsch pose recovery


@dataclass
class AvatarParticles:
    """The simulation particles of one avatar, in canonical space.

    Ordering: the avatar's N surface Gaussians first (particle i is Gaussian i), then interior
    filling, then bone particles.

    Attributes:
        positions: Canonical positions [m], shape (P, 3), float32.
        volumes: Rest volume per particle [m^3], shape (P,), float32.
        kinds: ``ParticleKind`` per particle, shape (P,), int32.
        bone_ids: Rig joint index for bone particles, -1 otherwise, shape (P,), int32.
        skin_indices: Top-k joint indices, shape (P, k), int32.
        skin_weights: Weights (rows sum to 1), shape (P, k), float32.
        visible: Whether the particle is rendered, shape (P,), bool. None = the surface Gaussians
            only; interior filling is rendered when asked for (``fill_avatar(render_interior=True)``),
            bone particles never.
    """

    positions: np.ndarray
    volumes: np.ndarray
    kinds: np.ndarray
    bone_ids: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    visible: np.ndarray | None = None

    def __post_init__(self) -> None:
        p = self.positions.shape[0] if isinstance(self.positions, np.ndarray) else -1
        if self.visible is None and isinstance(self.kinds, np.ndarray):
            self.visible = self.kinds == ParticleKind.SURFACE
        _check("visible", self.visible, (p,), np.bool_)
        _check("positions", self.positions, (-1, 3), np.float32)
        _check("volumes", self.volumes, (p,), np.float32)
        _check("kinds", self.kinds, (p,), np.int32)
        _check("bone_ids", self.bone_ids, (p,), np.int32)
        _check("skin_indices", self.skin_indices, (p, -1), np.int32)
        _check("skin_weights", self.skin_weights, (p, self.skin_indices.shape[1]), np.float32)

    def __len__(self) -> int:
        return int(self.positions.shape[0])
