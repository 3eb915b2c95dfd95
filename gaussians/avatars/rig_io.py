"""Rig files and avatar folders.

Rig file (``.npz``, written with ``allow_pickle=False``), format version 1:

=================  ===========  ========  ====================================================
key                shape        dtype     meaning
=================  ===========  ========  ====================================================
format_version     ()           int32     1
joint_names        (J,)         unicode   joint (bone) names
parents            (J,)         int32     parent index, -1 for the root, parents first
rest_transforms    (J, 4, 4)    float32   global rest joint frames [m] (column 3 = head)
tails              (J, 3)       float32   rest bone tails [m]
skin_indices       (N, k)       int32     top-k joint indices per Gaussian
skin_weights       (N, k)       float32   matching weights, rows sum to 1
name               ()           unicode   optional avatar name
garments           (N,)         int32     optional garment label per Gaussian (0 = none)
garment_names      (G,)         unicode   with ``garments``: the labels' names
canonical_pose     (J, 4, 4)    float32   optional: skinning transforms rest -> the Gaussians' pose;
                                          ``rest_transforms`` / ``tails`` are then the posed rig and
                                          ``motion_rest_transforms`` (J, 4, 4) / ``motion_tails``
                                          (J, 3) the rest rig motions are made for
=================  ===========  ========  ====================================================

Avatar folder (``save_avatar`` / ``load_avatar``): ``gaussians.ply`` (see ``gaussians.core.ply``),
``rig.npz`` (above; the skinning rows match the PLY rows) and, when the avatar has a mesh,
``mesh.npz`` with ``format_version``, ``vertices (V, 3) float32 [m]``, ``faces (T, 3) int32``,
``skin_indices (V, k) int32``, ``skin_weights (V, k) float32``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gaussians.core.atomic import atomic_open
from gaussians.core.ply import read_ply, write_ply
from gaussians.core.types import Avatar, Rig

__all__ = ["write_rig", "read_rig", "save_avatar", "load_avatar", "RIG_FORMAT_VERSION"]

RIG_FORMAT_VERSION = 1


def _save_npz_atomic(path: Path, **arrays: np.ndarray) -> None:
    with atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def _require(path: Path, data, keys: list[str]) -> None:
    for key in keys:
        if key not in data:
            raise ValueError(f"{path}: key {key!r} must be present, got keys {sorted(data.keys())}")


def _check_version(path: Path, data) -> None:
    version = int(data["format_version"])
    if version != RIG_FORMAT_VERSION:
        raise ValueError(f"{path}: format_version must be {RIG_FORMAT_VERSION}, got {version}")


def write_rig(
    path: str | os.PathLike, rig: Rig, skin_indices: np.ndarray, skin_weights: np.ndarray, name: str = "",
    garments: np.ndarray | None = None, garment_names: tuple[str, ...] = (),
    motion_rig: Rig | None = None, canonical_pose: np.ndarray | None = None,
) -> Path:
    """Write a rig and per-Gaussian skinning weights as a ``.npz`` (format in the module docstring).

    Args:
        path: Destination ``.npz`` (written atomically).
        rig: The skeleton.
        skin_indices: Joint indices, shape (N, k), int32, each in [0, J).
        skin_weights: Weights, shape (N, k), float32.
        name: Optional avatar name stored alongside.
        garments: Optional garment label per Gaussian (N,) int32, stored with ``garment_names``.

    Returns:
        The path written.
    """
    path = Path(path)
    if skin_indices.shape != skin_weights.shape or skin_indices.ndim != 2:
        raise ValueError(
            f"skin_indices and skin_weights must have the same (N, k) shape, got {skin_indices.shape} and {skin_weights.shape}"
        )
    if skin_indices.size and (skin_indices.min() < 0 or skin_indices.max() >= len(rig)):
        raise ValueError(f"skin_indices must be in [0, {len(rig)}), got range [{skin_indices.min()}, {skin_indices.max()}]")
    _save_npz_atomic(
        path,
        format_version=np.int32(RIG_FORMAT_VERSION),
        joint_names=np.array(rig.joint_names, dtype=np.str_),
        parents=rig.parents.astype(np.int32),
        rest_transforms=rig.rest_transforms.astype(np.float32),
        tails=rig.tails.astype(np.float32),
        skin_indices=skin_indices.astype(np.int32),
        skin_weights=skin_weights.astype(np.float32),
        name=np.str_(name),
        **({} if garments is None else {"garments": garments.astype(np.int32),
                                        "garment_names": np.array(garment_names, dtype=np.str_)}),
        **({} if canonical_pose is None else {"canonical_pose": np.asarray(canonical_pose, np.float32),
                                              "motion_rest_transforms": motion_rig.rest_transforms.astype(np.float32),
                                              "motion_tails": motion_rig.tails.astype(np.float32)}),
    )
    return path


def read_rig(path: str | os.PathLike) -> tuple[Rig, np.ndarray, np.ndarray]:
    """Read a rig file written by ``write_rig``.

    Returns:
        ``(rig, skin_indices (N, k) int32, skin_weights (N, k) float32)``.
    """
    path = Path(path)
    with np.load(path, allow_pickle=False) as data:
        _require(path, data, ["format_version", "joint_names", "parents", "rest_transforms", "tails", "skin_indices", "skin_weights"])
        _check_version(path, data)
        rig = Rig(
            joint_names=[str(s) for s in data["joint_names"]],
            parents=data["parents"].astype(np.int32),
            rest_transforms=data["rest_transforms"].astype(np.float32),
            tails=data["tails"].astype(np.float32),
        )
        return rig, data["skin_indices"].astype(np.int32), data["skin_weights"].astype(np.float32)


def _read_name(path: Path) -> str:
    with np.load(path, allow_pickle=False) as data:
        return str(data["name"]) if "name" in data else ""


def save_avatar(directory: str | os.PathLike, avatar: Avatar) -> Path:
    """Write ``gaussians.ply``, ``rig.npz`` and (if the avatar has a mesh) ``mesh.npz`` into ``directory``.

    Returns:
        The folder (created if needed).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_ply(directory / "gaussians.ply", avatar.cloud)
    write_rig(directory / "rig.npz", avatar.rig, avatar.skin_indices, avatar.skin_weights, name=avatar.name,
              garments=avatar.garments, garment_names=avatar.garment_names, motion_rig=avatar.motion_rig,
              canonical_pose=avatar.canonical_pose)
    if avatar.mesh_vertices is not None:
        if avatar.mesh_faces is None or avatar.mesh_skin_indices is None or avatar.mesh_skin_weights is None:
            raise ValueError("avatar mesh_faces, mesh_skin_indices and mesh_skin_weights must be set with mesh_vertices, got None")
        _save_npz_atomic(
            directory / "mesh.npz",
            format_version=np.int32(RIG_FORMAT_VERSION),
            vertices=avatar.mesh_vertices.astype(np.float32),
            faces=avatar.mesh_faces.astype(np.int32),
            skin_indices=avatar.mesh_skin_indices.astype(np.int32),
            skin_weights=avatar.mesh_skin_weights.astype(np.float32),
        )
    elif (directory / "mesh.npz").exists():
        (directory / "mesh.npz").unlink()
    return directory


def load_avatar(directory: str | os.PathLike) -> Avatar:
    """Read an avatar folder written by ``save_avatar``."""
    directory = Path(directory)
    for required in ("gaussians.ply", "rig.npz"):
        if not (directory / required).is_file():
            raise ValueError(f"{directory}: avatar folder must contain {required}, got {sorted(p.name for p in directory.iterdir()) if directory.is_dir() else 'no folder'}")
    cloud = read_ply(directory / "gaussians.ply")
    rig, idx, w = read_rig(directory / "rig.npz")
    if idx.shape[0] != len(cloud):
        raise ValueError(f"{directory / 'rig.npz'}: skin_indices must have {len(cloud)} rows (one per Gaussian), got {idx.shape[0]}")
    mesh = {}
    mesh_path = directory / "mesh.npz"
    if mesh_path.is_file():
        with np.load(mesh_path, allow_pickle=False) as data:
            _require(mesh_path, data, ["format_version", "vertices", "faces", "skin_indices", "skin_weights"])
            _check_version(mesh_path, data)
            mesh = dict(
                mesh_vertices=data["vertices"].astype(np.float32),
                mesh_faces=data["faces"].astype(np.int32),
                mesh_skin_indices=data["skin_indices"].astype(np.int32),
                mesh_skin_weights=data["skin_weights"].astype(np.float32),
            )
    with np.load(directory / "rig.npz", allow_pickle=False) as data:
        if "garments" in data:
            mesh["garments"] = data["garments"].astype(np.int32)
            mesh["garment_names"] = tuple(str(s) for s in data["garment_names"])
        if "canonical_pose" in data:
            _require(directory / "rig.npz", data, ["motion_rest_transforms", "motion_tails"])
            mesh["canonical_pose"] = data["canonical_pose"].astype(np.float32)
            mesh["motion_rig"] = Rig(list(rig.joint_names), rig.parents.copy(),
                                     data["motion_rest_transforms"].astype(np.float32), data["motion_tails"].astype(np.float32))
    return Avatar(cloud=cloud, rig=rig, skin_indices=idx, skin_weights=w, name=_read_name(directory / "rig.npz") or directory.name, **mesh)
