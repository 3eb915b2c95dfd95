"""A Gaussian avatar from an SMPL / SMPL-H / SMPL-X body model file (rest pose, given shape).

The model files are licensed (smpl-x.is.tue.mpg.de, registration required) and never shipped or
downloaded: the caller points ``model_path`` at their own copy. Two readers give the same result
for a ``.npz`` file:

* ``smplx`` (the PyPI package, ``pip install piavatar[smplx]``), preferred when importable: the
  model is built with ``smplx.create`` (flat hand mean, no PCA hands) and evaluated at zero pose;
  it also reads the ``.pkl`` releases.
* NumPy, for ``.npz`` files without the package: the rest mesh is
  ``v_template + shapedirs[..., :len(betas)] @ betas`` and the joints ``J_regressor @ rest``
  (exactly what SMPL's LBS gives at zero pose: the pose blend shapes vanish there).

World orientation: the SMPL family's model frame is already y up, facing +z, the body's left at
+x, like ours, so only a translation is applied: the lowest mesh vertex goes to ``y = 0`` and the
pelvis (joint 0) above ``x = z = 0``. SMPL's rest joint frames are axis aligned, so every rest
joint frame is the identity rotation at the joint; hence the axis-angle rotations of SMPL poses
are directly the ``R_j`` of ``motion.forward_kinematics`` (see ``gaussians.motion.amass``).

Joint names: the SMPL-X 55 (``SMPLX_JOINT_NAMES``, as in ``smplx/joint_names.py``), SMPL-H 52
(the 22 body joints and the 30 finger joints) or SMPL 24 by the model's joint count; ``joint_<i>``
otherwise.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from gaussians.core.geometry import mesh_volume
from gaussians.core.skinning import topk_weights
from gaussians.core.types import Avatar, Rig
from gaussians.particles.sampling import sample_surface, surface_gaussians

__all__ = [
    "build_smplx_avatar",
    "read_body_model",
    "BodyModel",
    "SMPL_BODY_JOINT_NAMES",
    "SMPL_JOINT_NAMES",
    "SMPLH_JOINT_NAMES",
    "SMPLX_JOINT_NAMES",
    "smpl_joint_names",
]

logger = logging.getLogger(__name__)

#: The 22 body joints shared by SMPL, SMPL-H and SMPL-X (pose vector order).
SMPL_BODY_JOINT_NAMES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
]  # fmt: skip

_FINGERS = [f"{f}{i}" for f in ("index", "middle", "pinky", "ring", "thumb") for i in (1, 2, 3)]
_HANDS = [f"left_{f}" for f in _FINGERS] + [f"right_{f}" for f in _FINGERS]

#: SMPL's 24 joints.
SMPL_JOINT_NAMES = SMPL_BODY_JOINT_NAMES + ["left_hand", "right_hand"]
#: SMPL-H's 52 joints (body, then 15 left and 15 right finger joints).
SMPLH_JOINT_NAMES = SMPL_BODY_JOINT_NAMES + _HANDS
#: SMPL-X's 55 joints (body, jaw, eyes, then the fingers), the names of ``smplx/joint_names.py``.
SMPLX_JOINT_NAMES = SMPL_BODY_JOINT_NAMES + ["jaw", "left_eye_smplhf", "right_eye_smplhf"] + _HANDS

_GENDERS = ("neutral", "male", "female")
_BACKENDS = ("auto", "smplx", "numpy")
_SKIN_RGB = np.array([0.80, 0.62, 0.52])


def smpl_joint_names(num_joints: int) -> list[str]:
    """Joint names for a model (or pose vector) with ``num_joints`` joints: SMPL-X 55, SMPL-H 52,
    SMPL 24, body-only 22, else ``joint_<i>``."""
    table = {55: SMPLX_JOINT_NAMES, 52: SMPLH_JOINT_NAMES, 24: SMPL_JOINT_NAMES, 22: SMPL_BODY_JOINT_NAMES}
    return list(table.get(num_joints, [f"joint_{i}" for i in range(num_joints)]))


class BodyModel:
    """A body model at zero pose in its own frame (y up, facing +z), float64.

    Attributes:
        vertices: Rest vertices of the given shape [m], shape (V, 3).
        faces: Triangles, shape (F, 3), int64.
        joints: Rest joint positions ``J_regressor @ vertices`` [m], shape (J, 3).
        parents: Parent per joint, -1 for the root, shape (J,), int64.
        weights: Dense LBS weights, shape (V, J).
        source: The model file read.
        backend: ``"smplx"`` or ``"numpy"``.
    """

    def __init__(self, vertices, faces, joints, parents, weights, source: str, backend: str):
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.joints = np.asarray(joints, np.float64)
        self.parents = np.asarray(parents, np.int64)
        self.weights = np.asarray(weights, np.float64)
        self.source = source
        self.backend = backend


def _resolve_model_file(model_path: str | os.PathLike, gender: str) -> Path:
    """The model file: ``model_path`` itself, or the first of the usual names inside that folder."""
    path = Path(model_path).expanduser()
    if path.is_file():
        return path
    if not path.is_dir():
        raise ValueError(f"model_path must be an SMPL-X model file or a folder holding one, got {str(path)!r} (does not exist)")
    g = gender.upper()
    names = []
    for prefix in ("SMPLX", "SMPLH", "SMPL"):
        for ext in ("npz", "pkl"):
            names += [f"{prefix}_{g}.{ext}", f"{prefix.lower()}/{prefix}_{g}.{ext}"]
    names += [f"{gender}/model.npz", f"smplh/{gender}/model.npz", f"smplx/{gender}/model.npz"]
    for name in names:
        if (path / name).is_file():
            return path / name
    raise ValueError(f"model_path {str(path)!r} must hold a body model file for gender {gender!r}; looked for {', '.join(names)}")


def _num_shape_dirs(num_joints: int, num_dirs: int) -> int:
    """How many of ``shapedirs``' columns are shape (not expression) directions (smplx's rule)."""
    if num_joints == 55:  # SMPL-X: 300 shape + 100 expression, or 10 + 10 in the 2019 release
        return 300 if num_dirs >= 400 else min(num_dirs, 10)
    return num_dirs


def _parents_from_kintree(kintree: np.ndarray) -> np.ndarray:
    p = np.asarray(kintree, dtype=np.int64)[0].copy()
    j = len(p)
    p[(p < 0) | (p >= j)] = -1  # the root is stored as -1 or 2**32 - 1
    p[0] = -1
    return p


def _read_numpy(file: Path, betas: np.ndarray) -> BodyModel:
    if file.suffix.lower() != ".npz":
        raise ValueError(f"model file {file} must be a .npz to be read without the smplx package "
                         f"(pip install 'piavatar[smplx]' reads .pkl models), got {file.suffix!r}")
    with np.load(file, allow_pickle=False) as data:
        missing = [k for k in ("v_template", "shapedirs", "J_regressor", "weights", "kintree_table", "f") if k not in data]
        if missing:
            raise ValueError(f"model file {file} must hold the SMPL keys v_template, shapedirs, J_regressor, weights, "
                             f"kintree_table, f; missing {missing}")
        try:
            v = np.asarray(data["v_template"], np.float64)
            dirs = np.asarray(data["shapedirs"], np.float64)
            jreg = np.asarray(data["J_regressor"], np.float64)
            weights = np.asarray(data["weights"], np.float64)
            kintree = np.asarray(data["kintree_table"])
            faces = np.asarray(data["f"], np.int64)
        except ValueError as e:  # object arrays (e.g. a sparse J_regressor) need pickle
            raise ValueError(f"model file {file}: {e}; convert it to plain arrays or install smplx") from None
    if dirs.ndim == 2:
        dirs = dirs[:, :, None]
    n_joints = jreg.shape[0]
    n_shape = _num_shape_dirs(n_joints, dirs.shape[-1])
    if len(betas) > n_shape:
        raise ValueError(f"betas must have at most {n_shape} values for {file.name}, got {len(betas)}")
    rest = v + dirs[..., : len(betas)] @ betas if len(betas) else v.copy()
    return BodyModel(rest, faces, jreg @ rest, _parents_from_kintree(kintree), weights, str(file), "numpy")


def _model_type(file: Path) -> str | None:
    """``smpl``, ``smplh`` or ``smplx`` from the file name prefix or (``.npz``) the joint count."""
    prefix = file.name.split("_")[0].lower()
    if prefix in ("smpl", "smplh", "smplx"):
        return prefix
    if file.suffix.lower() == ".npz":
        with np.load(file, allow_pickle=False) as data:
            if "kintree_table" in data:
                return {24: "smpl", 52: "smplh", 55: "smplx"}.get(int(np.shape(data["kintree_table"])[1]))
    return None


def _read_smplx(file: Path, gender: str, betas: np.ndarray) -> BodyModel:
    import smplx
    import torch

    model_type = _model_type(file)
    if model_type is None:
        raise ValueError(f"model file {file.name} must be named SMPL_*, SMPLH_* or SMPLX_* (or be an .npz of 24, 52 "
                         "or 55 joints) for the smplx package to read it")
    kwargs = {"gender": gender, "num_betas": max(len(betas), 10)}
    if model_type != "smpl":
        kwargs.update(ext=file.suffix.lower().lstrip("."), use_pca=False, flat_hand_mean=True)
    if model_type == "smplx":
        kwargs.update(use_face_contour=False)
    cls = {"smpl": smplx.SMPL, "smplh": smplx.SMPLH, "smplx": smplx.SMPLX}[model_type]
    model = cls(str(file), **kwargs)
    nb = int(model.num_betas)
    if len(betas) > nb:
        raise ValueError(f"betas must have at most {nb} values for {file.name}, got {len(betas)}")
    b = np.zeros((1, nb))
    b[0, : len(betas)] = betas
    with torch.no_grad():
        out = model(betas=torch.tensor(b, dtype=torch.float32), return_verts=True)
    n_joints = int(model.J_regressor.shape[0])
    faces = np.asarray(model.faces, np.int64)
    return BodyModel(
        out.vertices[0].double().cpu().numpy(), faces, out.joints[0, :n_joints].double().cpu().numpy(),
        model.parents.cpu().numpy().astype(np.int64), model.lbs_weights.double().cpu().numpy(), str(file), "smplx",
    )


def read_body_model(
    model_path: str | os.PathLike, gender: str = "neutral", betas: Sequence[float] | None = None, backend: str = "auto"
) -> BodyModel:
    """Read an SMPL / SMPL-H / SMPL-X model at zero pose with shape ``betas`` (its own frame).

    Args:
        model_path: A model file (``.npz``; ``.pkl`` needs ``smplx``) or a folder holding
            ``SMPLX_<GENDER>.npz`` (or ``smplx/SMPLX_<GENDER>.npz``, ``SMPLH_*``, ``SMPL_*``,
            ``<gender>/model.npz``).
        gender: ``neutral``, ``male`` or ``female`` (picks the file in a folder).
        betas: Shape coefficients (the first ``len(betas)`` shape directions); None = mean shape.
        backend: ``auto`` (``smplx`` when importable, except SMPL ``.npz`` files, which it cannot
            read), ``smplx`` or ``numpy``.
    """
    if gender not in _GENDERS:
        raise ValueError(f"gender must be one of {list(_GENDERS)}, got {gender!r}")
    if backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {list(_BACKENDS)}, got {backend!r}")
    b = np.zeros(0) if betas is None else np.asarray(betas, np.float64).reshape(-1)
    if not np.all(np.isfinite(b)):
        raise ValueError(f"betas must be finite numbers, got {b.tolist()}")
    file = _resolve_model_file(model_path, gender)
    if backend == "auto":
        try:
            import smplx  # noqa: F401

            model_type = _model_type(file)
            # smplx reads SMPL only from .pkl; an .npz SMPL (or an unnamed file) goes to NumPy
            smplx_ok = model_type is not None and not (model_type == "smpl" and file.suffix.lower() == ".npz")
        except ImportError:
            smplx_ok = False
        backend = "smplx" if smplx_ok else "numpy"
    return _read_smplx(file, gender, b) if backend == "smplx" else _read_numpy(file, b)


def _tails(heads: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """First child's head, or 5 cm on along the parent -> joint direction for leaves."""
    tails = np.empty_like(heads)
    for j in range(len(heads)):
        children = np.flatnonzero(parents == j)
        if len(children):
            tails[j] = heads[children[0]]
            continue
        d = heads[j] - heads[parents[j]] if parents[j] >= 0 else np.array([0.0, 1.0, 0.0])
        n = np.linalg.norm(d)
        tails[j] = heads[j] + 0.05 * (d / n if n > 1e-9 else np.array([0.0, 1.0, 0.0]))
    return tails


def _boundary_edge_count(faces: np.ndarray) -> int:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int(np.sum(counts != 2))


def build_smplx_avatar(
    model_path: str | os.PathLike,
    gender: str = "neutral",
    betas: Sequence[float] | None = None,
    num_gaussians: int = 15000,
    seed: int = 0,
    k_weights: int = 4,
    name: str = "smplx",
    backend: str = "auto",
) -> Avatar:
    """Build a canonical Gaussian avatar from an SMPL-X (or SMPL / SMPL-H) model's rest mesh.

    Args:
        model_path: The user's model file or folder (see ``read_body_model``).
        gender: ``neutral``, ``male`` or ``female``.
        betas: Shape coefficients; None = the mean shape.
        num_gaussians: Surface Gaussians N (area-weighted, evenly spread), >= 100.
        seed: Seed of the surface sampling and the colour noise.
        k_weights: Skinning influences kept per Gaussian / vertex.
        name: Avatar name.
        backend: ``auto``, ``smplx`` or ``numpy`` (see ``read_body_model``).

    Returns:
        The avatar, canonical (y up, feet at y = 0, pelvis above the origin, facing +z): N flat
        surface Gaussians (SH degree 0, opacity 0.95) of one uniform skin colour with +-0.02 noise
        per Gaussian (the body models carry no texture), the rig (SMPL joint names, identity rest
        rotations at the regressed joints, tails at the first child), top-k weights interpolated
        barycentrically from the model's per-vertex LBS weights, and the rest mesh with per-vertex
        top-k weights (for interior filling; SMPL-X is closed except around the eyes).
    """
    if num_gaussians < 100:
        raise ValueError(f"num_gaussians must be >= 100, got {num_gaussians}")
    t0 = time.perf_counter()
    model = read_body_model(model_path, gender, betas, backend)
    verts, faces, heads, parents = model.vertices.copy(), model.faces, model.joints.copy(), model.parents
    n_joints = len(heads)
    if model.weights.shape != (len(verts), n_joints):
        raise ValueError(f"{model.source}: weights must have shape ({len(verts)}, {n_joints}), got {model.weights.shape}")
    if np.any(parents >= np.arange(n_joints)):
        raise ValueError(f"{model.source}: every joint's parent must come before it, got parents {parents.tolist()}")
    used = np.unique(faces)
    offset = np.array([-heads[0, 0], -verts[used, 1].min(), -heads[0, 2]])
    verts += offset
    heads += offset
    if mesh_volume(verts, faces) < 0:
        faces = faces[:, [0, 2, 1]]
    open_edges = _boundary_edge_count(faces)
    if open_edges:
        logger.info("%s: %d mesh edges are not shared by exactly two triangles (SMPL-X: the eye sockets)",
                    model.source, open_edges)

    rest = np.tile(np.eye(4), (n_joints, 1, 1))
    rest[:, :3, 3] = heads
    rig = Rig(joint_names=smpl_joint_names(n_joints), parents=parents.astype(np.int32),
              rest_transforms=rest.astype(np.float32), tails=_tails(heads, parents).astype(np.float32))

    vdense = np.clip(model.weights, 0.0, None)
    mesh_idx, mesh_w = topk_weights(vdense, k_weights)
    samples = sample_surface(verts, faces, num_gaussians, seed=seed)
    gdense = np.einsum("nk,nkj->nj", samples.barycentrics, vdense[faces[samples.face_ids]])
    skin_idx, skin_w = topk_weights(gdense, k_weights)
    rng = np.random.default_rng(seed + 1)
    rgb = np.clip(_SKIN_RGB + rng.uniform(-0.02, 0.02, (num_gaussians, 3)), 0.0, 1.0)
    cloud = surface_gaussians(samples.points, samples.normals, samples.spacing, rgb)
    avatar = Avatar(
        cloud=cloud, rig=rig, skin_indices=skin_idx, skin_weights=skin_w,
        mesh_vertices=verts.astype(np.float32), mesh_faces=faces.astype(np.int32),
        mesh_skin_indices=mesh_idx, mesh_skin_weights=mesh_w, name=name,
    )  # fmt: skip
    logger.info(
        "SMPL-family avatar %r from %s (%s): %d joints, %d Gaussians, %d vertices, height %.3f m, volume %.4f m^3, in %.2f s",
        name, model.source, model.backend, n_joints, num_gaussians, len(verts), float(verts[used, 1].max()),
        mesh_volume(verts, faces), time.perf_counter() - t0,
    )
    return avatar
