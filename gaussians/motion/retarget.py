"""Retarget BVH motion capture onto a ``Rig`` (the Anny ``cmu_mb`` rig first), and sampled motions.

Method (bone directions, rig bone lengths kept):

1. Reference pose of the BVH: frame ``rest_frame`` of the file (default 0: the T-pose that the
   CMU conversions add as the first frame of every clip) or, with ``rest_frame=None``, the
   zero-rotation pose. The rig's reference is its rest pose (Anny: an A-pose). The BVH skeleton is first turned
   about the vertical so that its reference pose faces the rig's rest (best yaw over the mapped
   joints' horizontal positions, ``W_rest``); for the CMU clips on Anny it is under half a degree
   (both face +z, left at +x).
2. Rest alignment ``A_j`` per rig joint, parents first: the rotation taking the rig's rest bone
   direction (head -> head of the child the bone points to, or head -> tail for leaves, matched to
   the BVH's End Site) to the BVH bone direction in the reference pose, as the shortest arc
   *after* the parent's alignment: ``A_j = arc(A_parent d_rig -> d_bvh) A_parent``. So the
   A-pose -> T-pose difference is a pure swing per bone (an elbow bent at rest straightens about
   its hinge), and twist is inherited down the chain. ``A_root = I``; zero-length BVH bones
   (CMU ``LowerBack``, ``Neck``, ``LeftShoulder`` start at their parent) and bones without a
   matching child keep their parent's alignment.
3. Per frame, the global rig rotation of a mapped joint is ``Q_j(t) = W D_b(t) A_j`` with
   ``D_b(t) = G_b(t) G_b(ref)^-1`` the BVH joint's global rotation change since the reference pose
   (world axes) and ``W`` a yaw (below). Hence every mapped rig bone points exactly along its BVH
   bone, and turns about it as the BVH joint does. Unmapped rig joints follow their parent.
   Local rotations ``R_j = Q_parent^T Q_j`` go through ``motion.forward_kinematics`` (rotations
   about the rest heads, world axes), which keeps every rig bone length.
4. Root translation: the BVH root trajectory relative to the first retargeted frame,
   horizontally, and relative to the reference pose's root height, vertically, multiplied by
   ``k``, added to the rig's rest hip position (the first frame has the hips above the origin at
   the avatar's own hip height). By default ``k`` = (rig hip height above its lowest mapped joint)
   / (the same in the BVH reference pose): the capture scaled to the avatar's leg length, which
   keeps strides and hip drops in proportion; ``translation_scale=s`` uses ``k = s * scale``
   instead (``s = 1``: the capture's metres). The reference pose's root height is only a guess of
   where the floor is (CMU's added T-pose keeps the first frame's hip height with straight legs),
   so by default (``ground="contact"``) one constant vertical shift then puts the planted foot
   joints at their rest heights (``ground="clamp"`` also lifts frames that would put a foot joint
   below the rest toe height; ``"none"`` keeps the scaled trajectory).
5. Facing: the BVH is y up like our world, and the CMU T-pose faces +z with its left at +x like
   the rig. ``W = R_y(yaw_deg - heading)``: with ``heading="auto"`` (default) the capture's travel
   direction (first -> last root position; the mean facing of the root when it travels less than
   half a leg length) is turned to +z, so at ``yaw_deg=0`` the avatar walks along +z whether the
   clip went along +z or -z. ``"facing"``, ``"travel"`` and ``"keep"`` (no turn) choose explicitly.

``SampledMotion`` plays per-sample skinning transforms: between samples each joint's transform
relative to its parent is interpolated (rotation about the joint head slerped, any residual
translation lerped), so bone lengths stay exact in between too; at sample times the given
transforms are returned unchanged. ``end`` says what happens after the last sample: ``"hold"``
(keep the last pose), ``"loop"`` (start again; ``loop_offset`` can carry the root forward by a
fixed world translation per repeat) or ``"stop"`` (the last pose is returned but ``driven(t)`` is
False, meaning the simulation should stop driving the bones and let the body go).

Joint map: without one, a clip with every joint of the shipped CMU map on an Anny ``cmu_mb`` rig
uses that map (``CMU_TO_ANNY_CMU_MB``); any other clip or rig is matched by names and hierarchy
(``joint_matching.match_joints``: CMU, CMU ASF, Mixamo, SMPL, Biped, Unreal and generic names).
The map used is logged and kept in ``meta["joint_map"]`` / ``meta["joint_naming"]`` /
``meta["unmatched_rig"]`` (the pipeline writes it to ``metrics.json``).
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from gaussians.core.geometry import matrix_from_quat, quat_from_matrix, quat_slerp, shortest_arc
from gaussians.core.types import Rig
from gaussians.motion.base import Motion, forward_kinematics
from gaussians.motion.bvh import (
    BvhClip,
    bvh_forward_kinematics,
    end_site_positions,
    estimate_scale,
    read_bvh,
    resample,
    slice_frames,
)
from gaussians.motion.joint_matching import NAMINGS, match_joints

__all__ = [
    "SampledMotion",
    "CMU_TO_ANNY_CMU_MB",
    "default_joint_map",
    "load_joint_map",
    "check_joint_map",
    "resolve_joint_map",
    "retarget_bvh",
    "bvh_motion",
    "END_MODES",
]

logger = logging.getLogger(__name__)

END_MODES = ("hold", "loop", "stop")
GROUND_MODES = ("contact", "clamp", "none")
HEADING_MODES = ("auto", "travel", "facing", "keep")
#: Default ``finger_max_deg`` of ``retarget_bvh`` [deg].
FINGER_MAX_DEG = 90.0
#: Default ``finger_max_dps`` of ``retarget_bvh`` [deg/s].
FINGER_MAX_DPS = 1000.0
#: A finger joint slowed by ``finger_max_dps`` in more than this fraction of the frames is taken as noise.
FINGER_NOISE_FRACTION = 0.2

_CMU_JOINTS = [
    "Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LThumb",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RThumb",
]  # fmt: skip

#: CMU-style BVH joint -> Anny ``cmu_mb`` rig joint (same names except the index fingers).
CMU_TO_ANNY_CMU_MB: dict[str, str] = {
    **{name: name for name in _CMU_JOINTS},
    "LeftHandIndex1": "LeftHandFinger1",
    "RightHandIndex1": "RightHandFinger1",
}

#: Words in the names of foot joints (ground contact).
_FOOT_WORDS = ("Foot", "Toe", "foot", "toe")


def default_joint_map(rig: Rig) -> dict[str, str]:
    """The shipped BVH -> rig map for ``rig``: ``CMU_TO_ANNY_CMU_MB`` for an Anny ``cmu_mb`` rig.

    Raises:
        ValueError: when no shipped map fits the rig (pass ``joint_map`` then).
    """
    if set(CMU_TO_ANNY_CMU_MB.values()) == set(rig.joint_names):
        return dict(CMU_TO_ANNY_CMU_MB)
    raise ValueError(
        "joint_map must be given for this rig: the shipped map (CMU BVH -> Anny cmu_mb) needs the rig "
        f"joints {sorted(CMU_TO_ANNY_CMU_MB.values())}, got {rig.joint_names}"
    )


def _shipped_map_fits(clip: BvhClip, rig: Rig) -> bool:
    return set(CMU_TO_ANNY_CMU_MB.values()) == set(rig.joint_names) and set(CMU_TO_ANNY_CMU_MB) <= set(clip.joint_names)


def resolve_joint_map(clip: BvhClip, rig: Rig) -> tuple[dict[str, str], str, list[str]]:
    """The ``{bvh_joint: rig_joint}`` map ``retarget_bvh`` uses when none is given.

    The shipped map when it fits (an Anny ``cmu_mb`` rig and a clip holding every BVH joint the map
    names; results as before this function existed), else ``joint_matching.match_joints``. Rig
    joints that matter (pelvis, spine, head, legs, arms) and stay unmatched are logged in one
    warning with a suggested ``motion.joint_map``.

    Returns:
        ``(joint_map, naming, unmatched_rig)``: the map, the naming (``"cmu"`` for the shipped map,
        else ``JointMatch.naming``) and the rig joints without a BVH joint.

    Raises:
        ValueError: when no BVH joint matches the rig root; the message lists the clip's joints and
            suggests a ``motion.joint_map``.
    """
    if _shipped_map_fits(clip, rig):
        return dict(CMU_TO_ANNY_CMU_MB), "cmu", []
    m = match_joints(clip, rig)
    where = f"{clip.source}: " if clip.source else ""
    root = rig.joint_names[int(np.flatnonzero(rig.parents < 0)[0])]
    if root not in m.joint_map.values():
        raise ValueError(
            f"{where}motion.joint_map must be given: no BVH joint matches the rig root {root!r} by name or hierarchy "
            f"(BVH joints {clip.joint_names}; recognised namings {sorted(NAMINGS)}). Map BVH joints to rig joints "
            f"{rig.joint_names}, e.g.\n{m.suggestion()}"
        )
    if m.important_unmatched:
        logger.warning(
            "%sno BVH joint matches rig joints %s (naming %s); they follow their parents. Unmatched BVH joints: %s. "
            "To map them, set motion.joint_map, e.g.\n%s",
            where, m.important_unmatched, m.naming, m.unmatched_source, m.suggestion(),
        )
    return dict(m.joint_map), m.naming, list(m.unmatched_rig)


def load_joint_map(path: str | os.PathLike) -> dict[str, str]:
    """Read a ``{bvh_joint: rig_joint}`` map from a JSON or YAML file (a flat mapping of strings)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        data = yaml.safe_load(text)
    else:
        data = json.loads(text)
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ValueError(f"{path}: joint map must be a mapping of BVH joint names to rig joint names, got {type(data).__name__}")
    return dict(data)


def check_joint_map(clip: BvhClip, rig: Rig, joint_map: Mapping[str, str], required: Sequence[str] | None = None) -> None:
    """Check a BVH -> rig joint map; one ``ValueError`` lists every problem.

    Problems: BVH names not in the clip, rig names not in the rig, two BVH joints on one rig joint,
    and ``required`` rig joints (default: the rig root) that no BVH joint maps to.
    """
    problems = []
    unknown_bvh = sorted(k for k in joint_map if k not in clip.joint_names)
    if unknown_bvh:
        problems.append(f"BVH joints {unknown_bvh} are not in the clip (its joints are {clip.joint_names})")
    unknown_rig = sorted({v for v in joint_map.values() if v not in rig.joint_names})
    if unknown_rig:
        problems.append(f"rig joints {unknown_rig} are not in the rig (its joints are {rig.joint_names})")
    seen: dict[str, str] = {}
    dup = []
    for k, v in joint_map.items():
        if v in seen:
            dup.append(f"{seen[v]!r} and {k!r} -> {v!r}")
        seen[v] = k
    if dup:
        problems.append(f"rig joints must receive one BVH joint each, got {dup}")
    req = [rig.joint_names[int(np.flatnonzero(rig.parents < 0)[0])]] if required is None else list(required)
    mapped = set(joint_map.values())
    unmapped = [r for r in req if r not in mapped]
    if unmapped:
        problems.append(f"required rig joints {unmapped} are not mapped from any BVH joint")
    if problems:
        where = f"{clip.source}: " if clip.source else ""
        raise ValueError(where + "joint_map is invalid: " + "; ".join(problems))


# ------------------------------------------------------------------------------------------------
# Small rotation helpers
# ------------------------------------------------------------------------------------------------


def _ry(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _heading(forward: np.ndarray) -> float:
    """Circular-mean yaw [rad] (about +y, 0 = +z, +pi/2 = +x) of forward vectors, shape (T, 3)."""
    f = forward[:, [2, 0]]  # (z, x)
    n = np.linalg.norm(f, axis=1, keepdims=True)
    f = np.divide(f, n, out=np.zeros_like(f), where=n > 1e-9)
    m = f.mean(axis=0)
    return float(math.atan2(m[1], m[0])) if np.linalg.norm(m) > 1e-9 else 0.0


def _best_yaw(src: np.ndarray, dst: np.ndarray) -> float:
    """Yaw [rad] of ``R_y`` best taking the horizontal spread of ``src`` onto ``dst`` (both (N, 3))."""
    a = src - src.mean(axis=0)
    b = dst - dst.mean(axis=0)
    za = a[:, 2] + 1j * a[:, 0]  # R_y(theta) multiplies z + i x by exp(i theta)
    zb = b[:, 2] + 1j * b[:, 0]
    s = np.sum(np.conj(za) * zb)
    return float(np.angle(s)) if abs(s) > 1e-12 else 0.0


# ------------------------------------------------------------------------------------------------
# Sampled motion
# ------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class SampledMotion(Motion):
    """Skinning transforms given at sample times, interpolated in between.

    Args:
        rig: The skeleton the transforms drive (its rest heads are the rotation pivots).
        times: Sample times [s], strictly increasing, shape (T,), T >= 1.
        transforms: Skinning transforms per sample, shape (T, J, 4, 4), rigid.
        end: After the last sample: ``"hold"`` the last pose, ``"loop"`` back to the first sample
            (period ``times[-1] - times[0]``), or ``"stop"``: the last pose is returned and
            ``driven(t)`` becomes False (the caller should stop driving the bones). Before the
            first sample the first pose is held in every mode.
        loop_offset: With ``end="loop"``: world translation [m], shape (3,), added to the whole
            pose after each completed period (a walk cycle walks on); None = no offset.
        meta: Free-form information for callers (source file, scale, yaw, ...).

    ``duration_s`` is ``times[-1]``. Between samples each joint's transform relative to its
    parent, ``S_parent^-1 S_j = T(r_j) T(h_j) R_j T(-h_j)``, is interpolated (``R_j`` slerped,
    ``r_j`` lerped; ``r_j = 0`` for poses from forward kinematics), so bone lengths are exact.
    """

    rig: Rig
    times: np.ndarray
    transforms: np.ndarray
    end: str = "hold"
    loop_offset: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.end not in END_MODES:
            raise ValueError(f"end must be one of {list(END_MODES)}, got {self.end!r}")
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        s = np.asarray(self.transforms)
        j = len(self.rig)
        if s.shape != (len(self.times), j, 4, 4):
            raise ValueError(f"transforms must have shape ({len(self.times)}, {j}, 4, 4), got {s.shape}")
        if len(self.times) == 0:
            raise ValueError("times must hold at least one sample time, got none")
        if not np.all(np.isfinite(self.times)) or np.any(np.diff(self.times) <= 0):
            raise ValueError("times must be finite and strictly increasing, got " + np.array2string(self.times[:8]) + "...")
        if not np.all(np.isfinite(s)):
            raise ValueError("transforms must be finite, got inf or nan")
        self.transforms = s.astype(np.float32)
        if self.loop_offset is not None:
            self.loop_offset = np.asarray(self.loop_offset, dtype=np.float64).reshape(3)
        s64 = s.astype(np.float64)
        rel = s64.copy()
        for k, p in enumerate(self.rig.parents):
            if p >= 0:
                rel[:, k] = np.linalg.inv(s64[:, p]) @ s64[:, k]
        heads = self.rig.heads.astype(np.float64)
        rot = rel[..., :3, :3]
        self._residual = rel[..., :3, 3] - (heads - np.einsum("tjab,jb->tja", rot, heads))  # (T, J, 3)
        q = quat_from_matrix(rot)  # (T, J, 4)
        # Same hemisphere as the previous sample: flip by the running product of the signs.
        signs = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
        q[1:] *= np.cumprod(signs, axis=0)[..., None]
        self._quats = q
        self.num_joints = j
        self.duration_s = float(self.times[-1])

    @property
    def fps(self) -> float:
        """Mean sample rate [1/s] (0 for a single sample)."""
        return (len(self.times) - 1) / (self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0

    def driven(self, t: float) -> bool:
        """Whether the motion drives the avatar at time ``t`` [s]: False after the end with
        ``end="stop"``, True otherwise."""
        return not (self.end == "stop" and t > self.duration_s + 1e-9)

    def _map_times(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t0, t1 = self.times[0], self.times[-1]
        period = t1 - t0
        if self.end == "loop" and period > 0:
            rel = np.maximum(times - t0, 0.0)
            k = np.floor(rel / period + 1e-12)
            local = t0 + rel - k * period
            local = np.clip(local, t0, t1)
            return local, k
        return np.clip(times, t0, t1), np.zeros_like(times)

    def sample(self, times) -> np.ndarray:
        """Skinning transforms at ``times`` [s], shape (N, J, 4, 4), float32 (vectorised)."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        n, j = len(times), self.num_joints
        if n == 0:
            return np.zeros((0, j, 4, 4), np.float32)
        local, k = self._map_times(times)
        m = len(self.times)
        if m == 1:
            out = np.repeat(self.transforms, n, 0).astype(np.float64)
        else:
            i = np.clip(np.searchsorted(self.times, local, side="right") - 1, 0, m - 2)
            u = (local - self.times[i]) / (self.times[i + 1] - self.times[i])
            u = np.clip(u, 0.0, 1.0)
            q = quat_slerp(self._quats[i], self._quats[i + 1], np.repeat(u[:, None], j, 1))
            r = self._residual[i] + u[:, None, None] * (self._residual[i + 1] - self._residual[i])
            rot = matrix_from_quat(q)
            heads = self.rig.heads.astype(np.float64)
            rel = np.zeros((n, j, 4, 4))
            rel[..., :3, :3] = rot
            rel[..., :3, 3] = heads - np.einsum("njab,jb->nja", rot, heads) + r
            rel[..., 3, 3] = 1.0
            out = np.empty_like(rel)
            for jj, p in enumerate(self.rig.parents):
                out[:, jj] = rel[:, jj] if p < 0 else out[:, p] @ rel[:, jj]
            exact0, exact1 = u == 0.0, u == 1.0  # sample times: the stored transforms, unchanged
            out[exact0] = self.transforms[i[exact0]]
            out[exact1] = self.transforms[i[exact1] + 1]
        if self.loop_offset is not None and np.any(k > 0):
            out[..., :3, 3] += (k[:, None] * self.loop_offset[None, :])[:, None, :]
        return out.astype(np.float32)

    def skinning_transforms(self, t: float) -> np.ndarray:
        """Skinning transforms at time ``t`` [s], shape (J, 4, 4), float32."""
        return self.sample([t])[0]


# ------------------------------------------------------------------------------------------------
# Retargeting
# ------------------------------------------------------------------------------------------------


def _is_descendant(parents: np.ndarray, node: int, ancestor: int) -> bool:
    while node >= 0:
        node = int(parents[node])
        if node == ancestor:
            return True
    return False


def _rest_alignment(
    rig: Rig, joint_map: Mapping[str, str], clip: BvhClip, p0: np.ndarray, ends0: dict[int, np.ndarray]
) -> np.ndarray:
    """``A_j`` (J, 3, 3): rig rest bone directions -> BVH reference-pose bone directions (see module doc)."""
    inv = {v: clip.index(k) for k, v in joint_map.items()}
    heads = rig.heads.astype(np.float64)
    tails = rig.tails.astype(np.float64)
    n = len(rig)
    a = np.tile(np.eye(3), (n, 1, 1))
    children = [[c for c in range(n) if rig.parents[c] == j] for j in range(n)]
    for j in range(n):
        p = int(rig.parents[j])
        a_parent = np.eye(3) if p < 0 else a[p]
        a[j] = a_parent
        name = rig.joint_names[j]
        if p < 0 or name not in inv:
            continue
        b = inv[name]
        cands = [c for c in children[j] if rig.joint_names[c] in inv and _is_descendant(clip.parents, inv[rig.joint_names[c]], b)]
        if cands:
            c = min(cands, key=lambda c: np.linalg.norm(heads[c] - tails[j]))
            d_rig = heads[c] - heads[j]
            d_bvh = p0[inv[rig.joint_names[c]]] - p0[b]
        elif b in ends0:
            d_rig = tails[j] - heads[j]
            d_bvh = ends0[b] - p0[b]
        else:
            continue
        scale = max(np.linalg.norm(p0 - p0.mean(axis=0), axis=1).max(), 1e-12)
        if np.linalg.norm(d_rig) < 1e-6 or np.linalg.norm(d_bvh) < 1e-6 * scale:
            continue
        a[j] = shortest_arc(a_parent @ d_rig, d_bvh) @ a_parent
    return a


def finger_joints(rig: Rig) -> list[int]:
    """Rig joints below a hand (fingers, thumbs, a CMU ``FingerBase``), parents first.

    The hands are the topmost rig joints whose name reads as a hand or wrist
    (``joint_matching.parse_joint_name``: ``LeftHand``, ``left_wrist``, ``hand.L``, ...); every joint
    below them counts, whatever it is named.
    """
    from gaussians.motion.joint_matching import parse_joint_name

    is_hand = [(parse_joint_name(n)[1][:1] == ("hand",)) for n in rig.joint_names]
    out = []
    for j in range(len(rig)):
        chain, a = [], int(rig.parents[j])
        while a >= 0:
            chain.append(a)
            a = int(rig.parents[a])
        if any(is_hand[a] for a in chain):
            out.append(j)
    return out


def _limit_fingers(local: np.ndarray, ref: np.ndarray, joints: Sequence[int], max_deg: float | None,
                   max_step_deg: float | None) -> dict[int, tuple[int, float]]:
    """Limit, in place, how far ``joints`` turn from their reference pose and how fast, relative to their parents.

    ``local`` (T, J, 3, 3) are the rig's local rotations, ``ref`` (J, 3, 3) those of the reference pose.
    Frame by frame, the change ``ref^T local`` of each joint is first shortened along its own arc to at most
    ``max_deg``, then turns at most ``max_step_deg`` from the previous frame's (limited) change; None
    leaves that limit out.

    Returns:
        ``{joint: (frames slowed, frames clamped, largest turn from the reference before [deg])}`` for the
        joints changed.
    """
    report = {}
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    for j in joints:
        q = quat_from_matrix(np.swapaxes(ref[j], -1, -2)[None] @ local[:, j])  # (T, 4), w >= 0
        out = q.copy()
        slowed, clamped = np.zeros(len(q), bool), np.zeros(len(q), bool)
        for t in range(len(q)):  # clamp, then slow (a steady over-range bend is clamped, not slowed)
            angle = math.degrees(2.0 * math.acos(min(1.0, abs(float(out[t, 0])))))
            if max_deg is not None and angle > max_deg + 1e-9:
                out[t] = quat_slerp(identity, out[t], max_deg / angle)
                clamped[t] = True
            if max_step_deg is not None and t > 0:
                step = math.degrees(2.0 * math.acos(min(1.0, abs(float(np.dot(out[t - 1], out[t]))))))
                if step > max_step_deg + 1e-9:  # stays in range: both ends are
                    out[t] = quat_slerp(out[t - 1], out[t], max_step_deg / step)
                    slowed[t] = True
        changed = slowed | clamped
        if changed.any():
            local[changed, j] = ref[j] @ matrix_from_quat(out[changed])
            report[j] = (int(slowed.sum()), int(clamped.sum()),
                         float(np.degrees(2.0 * np.arccos(np.clip(q[:, 0], -1.0, 1.0))).max()))
    return report


def _contact_lift(posed: np.ndarray, rest_heads: np.ndarray, dt: float, speed_mps: float = 0.25, band_m: float = 0.05) -> float:
    """Vertical shift [m] putting planted foot joints at their rest heights (median over samples).

    ``posed``: foot-joint heads per frame [m], shape (T, F, 3); ``rest_heads``: (F, 3). A sample is
    planted when the joint moves slower than ``speed_mps`` and is within ``band_m`` of its lowest
    height over the clip. Without planted samples (a single frame, or always moving) the lowest
    sample of each joint is used.
    """
    y = posed[..., 1]
    err = y - rest_heads[None, :, 1]  # (T, F)
    if len(posed) < 2:
        return float(-err.min())
    v = np.linalg.norm(np.diff(posed, axis=0), axis=-1) / dt  # (T-1, F)
    speed = np.concatenate([v[:1], np.minimum(v[1:], v[:-1]), v[-1:]]) if len(v) > 1 else np.repeat(v, 2, 0)
    planted = (speed < speed_mps) & (y < y.min(axis=0, keepdims=True) + band_m)
    if not planted.any():
        return float(-np.median(err.min(axis=0)))
    return float(-np.median(err[planted]))


def _rest_clip(clip: BvhClip, rest_frame: int | None) -> BvhClip:
    if rest_frame is None:
        return BvhClip(clip.joint_names, clip.parents, clip.offsets, clip.channels, clip.end_sites,
                       np.zeros((1, clip.num_channels)), clip.frame_time_s, clip.source)  # fmt: skip
    if not -clip.num_frames <= rest_frame < clip.num_frames:
        raise ValueError(f"rest_frame must be None or a frame index in [0, {clip.num_frames}), got {rest_frame}")
    r = rest_frame % clip.num_frames
    return slice_frames(clip, r, r + 1)


def _check_playback(end: str, heading: str, headings, ground: str, grounds, yaw_deg: float) -> None:
    """Raise ValueError naming the first of ``end`` / ``heading`` / ``ground`` / ``yaw_deg`` not allowed
    (``end`` from ``END_MODES``, ``heading`` from ``headings``, ``ground`` from ``grounds``)."""
    if end not in END_MODES:
        raise ValueError(f"end must be one of {list(END_MODES)}, got {end!r}")
    if heading not in headings:
        raise ValueError(f"heading must be one of {list(headings)}, got {heading!r}")
    if ground not in grounds:
        raise ValueError(f"ground must be one of {list(grounds)}, got {ground!r}")
    if not math.isfinite(yaw_deg):
        raise ValueError(f"yaw_deg must be finite, got {yaw_deg}")


def retarget_bvh(
    clip: BvhClip,
    rig: Rig,
    joint_map: Mapping[str, str] | None = None,
    *,
    fps: float | None = None,
    start_frame: int = 1,
    end_frame: int | None = None,
    rest_frame: int | None = 0,
    scale: float | None = None,
    translation_scale: float | None = None,
    yaw_deg: float = 0.0,
    heading: str = "auto",
    ground: str = "contact",
    required: Sequence[str] | None = None,
    end: str = "hold",
    finger_max_deg: float | None = FINGER_MAX_DEG,
    finger_max_dps: float | None = FINGER_MAX_DPS,
) -> SampledMotion:
    """Retarget a BVH clip onto ``rig`` (method and conventions in the module docstring).

    Args:
        clip: The parsed BVH (file units).
        rig: The target skeleton (y up, facing +z, rest pose = its reference).
        joint_map: ``{bvh_joint: rig_joint}``; None = ``resolve_joint_map``: the shipped map when
            the clip and the rig fit it (it must then cover every rig joint), else a map matched by
            names and hierarchy (``joint_matching.match_joints``).
        fps: Resample the used frames to this rate [1/s] (``bvh.resample``); None keeps the file's.
        start_frame, end_frame: Frames ``start_frame:end_frame`` of the file are used (default 1:
            skip the T-pose that CMU conversions add as frame 0).
        rest_frame: File frame used as the BVH's reference pose (default 0, the CMU T-pose), or
            None for the zero-rotation pose.
        scale: Metres per file unit; None = ``bvh.estimate_scale`` on the reference pose (only used
            with ``translation_scale`` and for the metadata).
        translation_scale: None = scale the root trajectory to the avatar's leg length (default);
            a number ``s`` = the capture's trajectory in metres times ``s``.
        yaw_deg: Extra rotation of the whole motion about +y [deg] (positive turns +z to +x).
        heading: What is turned to +z before ``yaw_deg``: ``"auto"`` (default) the travel direction
            (first -> last root position) when the root travels more than half a leg length,
            else the facing; ``"travel"``; ``"facing"`` (circular mean over the used frames of the
            root's forward axis); ``"keep"`` (no turn).
        ground: ``"contact"`` (default): shift the motion vertically by one constant so that foot
            joints (names with Foot / Toe) are at their rest heights, on average, while they are
            planted (slower than 0.25 m/s and within 5 cm of their lowest point); ``"clamp"``: the
            same, then lift single frames where a foot-joint head would go below the lowest rest
            foot-joint head; ``"none"``: the scaled capture trajectory unchanged.
        required: Rig joints that must be mapped; None = every rig joint with the shipped map,
            the rig root with a given or matched map.
        end: ``"hold"``, ``"loop"`` or ``"stop"`` (see ``SampledMotion``).
        finger_max_deg: How far [deg] a finger or thumb joint (rig joints below a hand, ``finger_joints``)
            may turn from its reference pose relative to its parent; a larger turn is shortened along its
            own arc to this and logged. Default 90 (a finger's flexion range): the CMU clips stay within
            66 deg, while noisy or broken finger channels cannot fold the hand through itself.
            ``0``: the fingers keep their reference pose (their channels are ignored); None: no limit.
        finger_max_dps: How fast [deg/s] such a joint may turn (relative to its parent); faster turns are
            slowed to this, frame by frame. Default 1000: the CMU clips at 30 fps stay within 540 deg/s (at
            their own 120 fps single-frame glitches reach 2000 deg/s and are slowed); None: no limit. A
            joint slowed in over 20 % of the frames (``FINGER_NOISE_FRACTION``) carries noise, not motion:
            its channels are ignored (reference pose) with a warning.

    Returns:
        A ``SampledMotion`` starting at t = 0 with one sample per used (resampled) frame; its
        ``meta`` holds the source, the scale, ``k`` (``translation_k``), ``rest_yaw_deg``,
        ``heading_deg`` / ``facing_deg`` / ``travel_deg``, the ground lift [m], ``joint_map`` (the map
        used), ``joint_naming`` (``"given"``, ``"cmu"`` for the shipped map, or the matched naming) and
        ``unmatched_rig`` (rig joints no BVH joint drives), ``ignored_bvh`` (BVH joints that drive no rig
        joint), ``fingers_limited`` (``{rig joint: {"slowed": frames, "clamped": frames}}``) and
        ``fingers_ignored`` (rig finger joints whose channels were taken as noise).
    """
    if finger_max_deg is not None and not (math.isfinite(finger_max_deg) and 0 <= finger_max_deg <= 180):
        raise ValueError(f"finger_max_deg must be None or a number of degrees in [0, 180], got {finger_max_deg!r}")
    if finger_max_dps is not None and not (math.isfinite(finger_max_dps) and finger_max_dps > 0):
        raise ValueError(f"finger_max_dps must be None or a number of degrees per second > 0, got {finger_max_dps!r}")
    naming = "given"
    if joint_map is None:
        joint_map, naming, _ = resolve_joint_map(clip, rig)
        if required is None and _shipped_map_fits(clip, rig):
            required = list(rig.joint_names)
    check_joint_map(clip, rig, joint_map, required)
    joint_map = dict(joint_map)
    logger.info("%s: joint map (%s): %s", clip.source, naming, ", ".join(f"{k}->{v}" for k, v in joint_map.items()))
    ignored = [n for n in clip.joint_names if n not in joint_map]
    if ignored:  # e.g. the finger chains of a Mixamo clip on a rig with one joint per finger group
        logger.info("%s: BVH joints ignored (no rig joint): %s", clip.source, ", ".join(ignored))
    _check_playback(end, heading, HEADING_MODES, ground, GROUND_MODES, yaw_deg)
    rest = _rest_clip(clip, rest_frame)
    used = slice_frames(clip, start_frame, end_frame)
    if fps is not None:
        used = resample(used, fps)
    if scale is None:
        scale = estimate_scale(rest, frame=0)
    elif not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be None or a finite number > 0, got {scale}")

    g, p = bvh_forward_kinematics(used)  # (T, B, 3, 3), (T, B, 3)
    g0, p0 = bvh_forward_kinematics(rest)
    g0, p0 = g0[0], p0[0]
    ends0 = {j: v[0] for j, v in end_site_positions(rest).items()}

    names = rig.joint_names
    mapped_rig = [j for j, n in enumerate(names) if n in joint_map.values()]
    inv = {v: clip.index(k) for k, v in joint_map.items()}
    b_of = np.array([inv[names[j]] for j in mapped_rig])
    heads = rig.heads.astype(np.float64)

    # 1. Yaw of the BVH reference pose onto the rig's rest pose.
    rest_yaw = _best_yaw(p0[b_of], heads[mapped_rig])
    w_rest = _ry(rest_yaw)
    g = w_rest @ g
    p = p @ w_rest.T
    g0 = w_rest @ g0
    p0 = p0 @ w_rest.T
    ends0 = {j: w_rest @ v for j, v in ends0.items()}

    # 2. Rest alignment per rig joint.
    a = _rest_alignment(rig, joint_map, clip, p0, ends0)

    # 3. Global rotation changes since the reference pose; facing.
    d = g @ np.swapaxes(g0, -1, -2)[None]  # D_b(t) = G_b(t) G_b(ref)^T, (T, B, 3, 3)
    root_rig = int(np.flatnonzero(rig.parents < 0)[0])
    b_root = inv[names[root_rig]]
    facing = _heading(d[:, b_root] @ np.array([0.0, 0.0, 1.0]))
    travel_vec = p[-1, b_root] - p[0, b_root]
    travel_len = float(np.hypot(travel_vec[0], travel_vec[2]))
    travel = math.atan2(travel_vec[0], travel_vec[2]) if travel_len > 0 else facing
    bvh_leg = p0[b_root, 1] - p0[b_of, 1].min()
    if heading == "keep":
        heading_rad = 0.0
    elif heading == "facing" or (heading == "auto" and not travel_len > 0.5 * bvh_leg):
        heading_rad = facing
    else:
        heading_rad = travel
    w = _ry(math.radians(yaw_deg) - heading_rad)
    t_count = used.num_frames
    q = np.empty((t_count, len(rig), 3, 3))
    for j in range(len(rig)):
        par = int(rig.parents[j])
        if names[j] in inv:
            q[:, j] = w @ d[:, inv[names[j]]] @ a[j]
        elif par >= 0:
            q[:, j] = q[:, par]
        else:
            q[:, j] = w
    local = q.copy()
    for j in range(len(rig)):
        par = int(rig.parents[j])
        if par >= 0:
            local[:, j] = np.swapaxes(q[:, par], -1, -2) @ q[:, j]
    clamped, noisy = {}, []
    if finger_max_deg is not None or finger_max_dps is not None:
        # Reference-pose locals (D = I): A_parent^T A_j; the joints below a finger keep their own turn.
        ref = np.stack([a[j] if rig.parents[j] < 0 else a[rig.parents[j]].T @ a[j] for j in range(len(rig))])
        step = None if finger_max_dps is None else finger_max_dps * used.frame_time_s
        clamped = _limit_fingers(local, ref, [j for j in finger_joints(rig) if names[j] in inv], finger_max_deg, step)
        noisy = [j for j, (n, _, _) in clamped.items() if n > FINGER_NOISE_FRACTION * t_count]
        for j in noisy:  # mostly too fast: noise, not motion; the finger keeps its reference pose
            local[:, j] = ref[j]
        if noisy:
            logger.warning("%s: finger/thumb channels of %s turn faster than %g deg/s in over %d%% of the frames: "
                           "taken as noise and ignored (they keep the reference pose)", clip.source,
                           [names[j] for j in noisy], finger_max_dps, round(100 * FINGER_NOISE_FRACTION))
        if len(noisy) < len(clamped):
            logger.info("%s: finger/thumb rotations limited to %s deg from the reference pose and %s deg/s: %s",
                        clip.source, finger_max_deg, finger_max_dps, ", ".join(
                            f"{names[j]} (slowed in {n} and clamped in {c} of {t_count} frames, up to {m:.0f} deg)"
                            for j, (n, c, m) in clamped.items() if j not in noisy))

    # 4. Root translation.
    rig_ref = heads[root_rig, 1] - heads[mapped_rig, 1].min()
    bvh_ref = p0[b_root, 1] - p0[b_of, 1].min()
    if translation_scale is None:
        if not (rig_ref > 0 and bvh_ref > 0):
            raise ValueError(
                f"the root must be above the lowest mapped joint in both rest poses to scale the trajectory, "
                f"got rig {rig_ref:.4g} m and BVH {bvh_ref:.4g} units; pass translation_scale"
            )
        k = rig_ref / bvh_ref
    else:
        if not (math.isfinite(translation_scale) and translation_scale > 0):
            raise ValueError(f"translation_scale must be None or a finite number > 0, got {translation_scale}")
        k = translation_scale * scale
    root = p[:, b_root]
    disp = (root - root[0]) @ w.T
    offset = np.zeros((t_count, 3))
    offset[:, [0, 2]] = k * disp[:, [0, 2]]
    offset[:, 1] = k * (root[:, 1] - p0[b_root, 1])
    s = forward_kinematics(rig, local, offset)

    lift = 0.0
    if ground != "none":
        feet = [j for j in mapped_rig if any(w_ in names[j] for w_ in _FOOT_WORDS)] or mapped_rig
        sf = s[:, feet].astype(np.float64)
        posed = np.einsum("tjab,jb->tja", sf[..., :3, :3], heads[feet]) + sf[..., :3, 3]
        lift = _contact_lift(posed, heads[feet], used.frame_time_s)
        offset[:, 1] += lift
        if ground == "clamp":
            low = posed[..., 1].min(axis=1) + lift
            offset[:, 1] += np.maximum(heads[feet, 1].min() - low, 0.0)
        s = forward_kinematics(rig, local, offset)
    times = np.arange(t_count) * used.frame_time_s
    meta = {
        "source": clip.source,
        "frames": (start_frame, end_frame),
        "fps": used.fps,
        "scale_m_per_unit": float(scale),
        "translation_k": float(k),
        "heading_deg": math.degrees(heading_rad),
        "facing_deg": math.degrees(facing),
        "travel_deg": math.degrees(travel),
        "rest_yaw_deg": math.degrees(rest_yaw),
        "yaw_deg": float(yaw_deg),
        "ground_lift_m": float(lift),
        "joint_map": joint_map,
        "joint_naming": naming,
        "unmatched_rig": [n for n in names if n not in joint_map.values()],
        "ignored_bvh": ignored,
        "fingers_limited": {names[j]: {"slowed": n, "clamped": c} for j, (n, c, _) in clamped.items() if j not in noisy},
        "fingers_ignored": [names[j] for j in noisy],
    }
    logger.info(
        "retargeted %s: %d frames at %.4g fps onto %d rig joints (%d mapped), k=%.4g, heading %.1f deg",
        clip.source, t_count, used.fps, len(rig), len(mapped_rig), k, meta["heading_deg"],
    )
    return SampledMotion(rig, times, s, end=end, meta=meta)


def bvh_motion(
    path: str | os.PathLike,
    rig: Rig,
    joint_map: Mapping[str, str] | None = None,
    fps: float | None = None,
    start_frame: int = 1,
    end_frame: int | None = None,
    scale: float | None = None,
    yaw_deg: float = 0.0,
    end: str = "hold",
    **kwargs,
) -> SampledMotion:
    """Read a BVH file and retarget it onto ``rig`` (``retarget_bvh``; ``kwargs`` go there too:
    ``rest_frame``, ``translation_scale``, ``heading``, ``ground``, ``required``).

    ``start_frame=1`` skips the T-pose CMU conversions add as frame 0 (it stays the reference pose).
    """
    clip = read_bvh(path)
    return retarget_bvh(
        clip, rig, joint_map, fps=fps, start_frame=start_frame, end_frame=end_frame, scale=scale,
        yaw_deg=yaw_deg, end=end, **kwargs,
    )  # fmt: skip
