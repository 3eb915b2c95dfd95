"""AMASS motions (SMPL-X / SMPL-H pose sequences in ``.npz``) on an SMPL-family rig.

An AMASS file holds, per frame, the axis-angle rotation of every joint relative to its parent
(``poses``, (T, 3 J): SMPL-X 55 joints = 165 numbers, SMPL-H 52 = 156; the first three are the
root orientation), the root translation ``trans`` (T, 3) [m] and the capture rate
(``mocap_framerate`` or ``mocap_frame_rate``); ``betas`` and ``gender`` describe the subject
(``read_amass`` returns them, e.g. to build a matching avatar; the motion itself does not use them).

Method:

1. Joints are matched by name: the pose vector's joints are named by their count
   (``smpl_joint_names``) and each rig joint takes the rotation of the source joint of the same
   name; rig joints without one (SMPL-X's jaw and eyes under an SMPL-H clip) keep their rest
   rotation, source joints without a rig joint (fingers on an SMPL rig) are dropped. The rig must
   have the 22 SMPL body joints (``build_smplx_avatar`` makes such rigs).
2. SMPL's rest joint frames are axis aligned and its model frame is our y-up, +z-facing frame, so
   the axis-angle rotations are directly the ``R_j`` of ``motion.forward_kinematics`` (rotations
   about the rest joint heads) for every joint below the root.
3. AMASS's world is z up: a point maps to ours as ``(x, y, z) -> (x, z, -y)`` (``AMASS_TO_WORLD``),
   and the whole motion is then turned about +y by ``W = R_y(yaw_deg - heading)``, ``heading``
   being the yaw of the body's forward axis (model +z) at the first used frame
   (``heading="facing"``, the default: the subject starts facing +z) or 0 (``"keep"``). The root
   rotation is ``W AMASS_TO_WORLD R_root``.
4. Root translation: ``W AMASS_TO_WORLD (trans(t) - trans(t0))``, so the pelvis starts above the
   origin at its rest height and then follows ``trans`` exactly. AMASS's own floor is not used
   (it needs the subject's model-frame pelvis offset, which a rig does not carry); instead, with
   ``ground="contact"`` (default), one constant vertical shift puts the planted foot joints at
   their rest heights, as for BVH clips (``retarget``); ``ground="none"`` keeps the first frame's
   pelvis at its rest height.
5. Skinning transforms ``S = G_posed G_rest^-1`` by forward kinematics, then resampled to ``fps``
   by ``SampledMotion``'s own interpolation (rotations relative to the parent slerped, the root
   translation lerped); source frames are reproduced exactly where the times coincide.
"""

from __future__ import annotations

import logging
import math
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaussians.avatars.smplx import SMPL_BODY_JOINT_NAMES, smpl_joint_names
from gaussians.core.geometry import matrix_from_quat, quat_from_axis_angle
from gaussians.core.types import Rig
from gaussians.motion.base import forward_kinematics
from gaussians.motion.retarget import _FOOT_WORDS, SampledMotion, _check_playback, _contact_lift, _heading, _ry

__all__ = ["AmassClip", "read_amass", "amass_motion", "AMASS_TO_WORLD"]

logger = logging.getLogger(__name__)

#: Rotation taking AMASS's z-up world to our y-up world: (x, y, z) -> (x, z, -y).
AMASS_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_HEADINGS = ("facing", "keep")
_GROUNDS = ("contact", "none")


@dataclass
class AmassClip:
    """One AMASS sequence as stored (AMASS's z-up world).

    Attributes:
        poses: Axis-angle rotations per joint [rad], shape (T, J, 3), float64 (joint 0: root
            orientation in AMASS's world, the others relative to their parent).
        trans: Root translation [m], shape (T, 3), float64.
        fps: Capture rate [1/s].
        joint_names: Names of the J pose joints (SMPL-X 55, SMPL-H 52, SMPL 24 or body 22).
        betas: Subject shape coefficients, shape (B,), or None.
        gender: Subject gender (``neutral``, ``male``, ``female``), or None.
        source: The file read.
    """

    poses: np.ndarray
    trans: np.ndarray
    fps: float
    joint_names: list[str]
    betas: np.ndarray | None
    gender: str | None
    source: str

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])


def read_amass(path: str | os.PathLike) -> AmassClip:
    """Read an AMASS ``.npz`` (keys ``poses``, ``trans``, ``mocap_framerate`` or
    ``mocap_frame_rate``; optional ``betas``, ``gender``)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"AMASS file {str(path)!r} does not exist")
    try:
        return _read_amass(path)
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, TypeError) as e:  # truncated or not an archive
        raise ValueError(f"AMASS file {path} must be a NumPy .npz archive: {e}") from None
    except ValueError as e:
        if str(path) in str(e):
            raise
        raise ValueError(f"AMASS file {path}: {e}") from None  # e.g. a member that is no number array


def _read_amass(path: Path) -> AmassClip:
    data = np.load(path, allow_pickle=False)
    with data:
        keys = set(data.files)
        if "poses" not in keys or "trans" not in keys:
            raise ValueError(f"AMASS file {path} must hold 'poses' and 'trans' (a shape.npz holds only betas), "
                             f"got keys {sorted(keys)}")
        rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in keys), None)
        if rate_key is None:
            raise ValueError(f"AMASS file {path} must hold 'mocap_framerate' or 'mocap_frame_rate', got keys {sorted(keys)}")
        poses = np.asarray(data["poses"], np.float64)
        trans = np.asarray(data["trans"], np.float64)
        fps = float(np.asarray(data[rate_key]).reshape(-1)[0])
        betas = np.asarray(data["betas"], np.float64).reshape(-1) if "betas" in keys else None
        gender = None
        if "gender" in keys:
            try:
                g = np.asarray(data["gender"]).reshape(-1)[0]
                gender = (g.decode() if isinstance(g, bytes) else str(g)).strip().lower()
            except ValueError:  # stored as a pickled object: not read (allow_pickle=False)
                logger.warning("AMASS file %s: 'gender' is a pickled object; ignored", path)
    allowed = {22: 66, 24: 72, 52: 156, 55: 165}
    if poses.ndim != 2 or poses.shape[1] not in allowed.values():
        raise ValueError(f"{path}: poses must have shape (T, 66 | 72 | 156 | 165) (22, 24, 52 or 55 joints), got {poses.shape}")
    if trans.shape != (poses.shape[0], 3):
        raise ValueError(f"{path}: trans must have shape ({poses.shape[0]}, 3), got {trans.shape}")
    if poses.shape[0] == 0:
        raise ValueError(f"{path}: must hold at least one frame, got none")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"{path}: {rate_key} must be a finite number > 0, got {fps}")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(trans))):
        raise ValueError(f"{path}: poses and trans must be finite, got inf or nan")
    n_joints = poses.shape[1] // 3
    return AmassClip(poses.reshape(-1, n_joints, 3), trans, fps, smpl_joint_names(n_joints), betas, gender, str(path))


def _axis_angle_matrices(aa: np.ndarray) -> np.ndarray:
    """Rotation matrices of axis-angle vectors [rad], shape (..., 3) -> (..., 3, 3), float64."""
    angle = np.linalg.norm(aa, axis=-1)
    return matrix_from_quat(quat_from_axis_angle(aa, angle))


def amass_motion(
    path: str | os.PathLike,
    rig: Rig,
    fps: float | None,
    start_frame: int = 0,
    end_frame: int | None = None,
    end: str = "hold",
    yaw_deg: float = 0.0,
    *,
    heading: str = "facing",
    ground: str = "contact",
) -> SampledMotion:
    """An AMASS sequence as a ``SampledMotion`` of an SMPL-family rig (method in the module docstring).

    Args:
        path: The AMASS ``.npz``.
        rig: A rig with the SMPL joint names and identity rest rotations (``build_smplx_avatar``).
        fps: Output sample rate [1/s]; None keeps the capture's.
        start_frame, end_frame: Capture frames ``start_frame:end_frame`` are used (Python slice).
        end: ``"hold"``, ``"loop"`` or ``"stop"`` (see ``SampledMotion``).
        yaw_deg: Extra rotation of the whole motion about +y [deg] (positive turns +z to +x).
        heading: ``"facing"`` (turn the first used frame's facing to +z) or ``"keep"``.
        ground: ``"contact"`` (planted foot joints at their rest heights) or ``"none"``.

    Returns:
        A ``SampledMotion`` starting at t = 0; its ``meta`` holds the source, the capture and
        output rates, the frames used, the heading [deg], the ground lift [m], betas and gender.
    """
    _check_playback(end, heading, _HEADINGS, ground, _GROUNDS, yaw_deg)
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be None or a finite number > 0, got {fps}")
    missing = [n for n in SMPL_BODY_JOINT_NAMES if n not in rig.joint_names]
    if missing:
        raise ValueError(f"rig must have the SMPL body joints to play an AMASS motion (build it with build_smplx_avatar); "
                         f"missing {missing}")
    root = int(np.flatnonzero(rig.parents < 0)[0])
    if rig.joint_names[root] != "pelvis":
        raise ValueError(f"rig root must be 'pelvis' to play an AMASS motion, got {rig.joint_names[root]!r}")
    clip = read_amass(path)
    poses = clip.poses[start_frame:end_frame]
    trans = clip.trans[start_frame:end_frame]
    if len(poses) == 0:
        raise ValueError(f"frames {start_frame}:{end_frame} must select at least one of the {clip.num_frames} frames of {path}, got none")

    # Local rotations by joint name; the root in our world, turned to face +z.
    src = {n: i for i, n in enumerate(clip.joint_names)}
    local = np.tile(np.eye(3), (len(poses), len(rig), 1, 1))
    mapped = [j for j, n in enumerate(rig.joint_names) if n in src]
    local[:, mapped] = _axis_angle_matrices(poses[:, [src[rig.joint_names[j]] for j in mapped]])
    dropped = [n for n in clip.joint_names if n not in rig.joint_names]
    if dropped:
        logger.info("AMASS %s: %d source joints have no rig joint and are dropped: %s", path, len(dropped), dropped)
    world_root = AMASS_TO_WORLD @ local[:, root]
    heading_rad = _heading(world_root[:1] @ np.array([0.0, 0.0, 1.0])) if heading == "facing" else 0.0
    w = _ry(math.radians(yaw_deg) - heading_rad) @ AMASS_TO_WORLD
    local[:, root] = w @ local[:, root]
    offset = (trans - trans[0]) @ w.T

    s = forward_kinematics(rig, local, offset)
    lift = 0.0
    dt = 1.0 / clip.fps
    if ground == "contact":
        names = rig.joint_names
        feet = [j for j in mapped if any(x in names[j] for x in _FOOT_WORDS)] or mapped
        heads = rig.heads.astype(np.float64)
        sf = s[:, feet].astype(np.float64)
        posed = np.einsum("tjab,jb->tja", sf[..., :3, :3], heads[feet]) + sf[..., :3, 3]
        lift = _contact_lift(posed, heads[feet], dt)
        offset[:, 1] += lift
        s = forward_kinematics(rig, local, offset)

    src_times = np.arange(len(poses)) * dt
    meta = {
        "source": clip.source, "frames": (start_frame, end_frame), "capture_fps": clip.fps,
        "fps": clip.fps if fps is None else float(fps), "heading_deg": math.degrees(heading_rad),
        "yaw_deg": float(yaw_deg), "ground_lift_m": float(lift), "source_joints": len(clip.joint_names),
        "betas": None if clip.betas is None else clip.betas.tolist(), "gender": clip.gender,
    }  # fmt: skip
    motion = SampledMotion(rig, src_times, s, end=end, meta=meta)
    if fps is not None and len(poses) > 1 and abs(fps - clip.fps) > 1e-9 * clip.fps:
        n_new = int(math.floor(src_times[-1] * fps + 1e-6)) + 1
        pos = np.arange(n_new) * (clip.fps / fps)  # position in source frames
        k = np.rint(pos)
        times = np.where(np.abs(pos - k) < 1e-6, k * dt, np.arange(n_new) / fps)  # coinciding: the source time exactly
        motion = SampledMotion(rig, np.arange(n_new) / fps, motion.sample(np.minimum(times, src_times[-1])), end=end, meta=meta)
    logger.info(
        "AMASS %s: %d frames at %.4g fps -> %d samples at %.4g fps on %d rig joints (%d driven), heading %.1f deg",
        path, len(poses), clip.fps, len(motion.times), meta["fps"], len(rig), len(mapped), meta["heading_deg"],
    )
    return motion
