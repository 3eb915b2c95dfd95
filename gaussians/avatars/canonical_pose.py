"""Canonical poses of trained avatars, and motions played from them.

Trainers keep their Gaussians in different canonical poses. The four hypotheses used here are
defined on the Anny ``cmu_mb`` rig by target bone directions in our world (y up, facing +z, the
avatar's left at +x), the right side mirrored:

=======  =====================================  ==========================================
name     arms (upper arm and forearm)           legs (thigh and shin)
=======  =====================================  ==========================================
``t``    horizontal, straight                   as the rig's rest (straight down)
``a``    45 deg below horizontal, straight      as the rig's rest
``da``   horizontal, straight                   30 deg out from vertical (SNARF / InstantAvatar "Da-pose")
``star`` horizontal, straight                   45 deg out from vertical (HumanNeRF / GauHuman "big pose")
=======  =====================================  ==========================================

Feet stay flat (their rest orientation in the world). The rotations are local rotations about the
rest heads with world axes, as ``gaussians.motion.forward_kinematics`` takes them.

A *canonical pose* ``C`` (J, 4, 4) is the skinning transforms from a rig's rest pose to the pose the
avatar's Gaussians are in. A motion made for the rest rig, ``S(t)``, plays on the canonical-pose
avatar as ``S(t) C^-1`` (``RebasedMotion``): each joint's transform from where the Gaussians are to
where the motion puts them, so an idle motion brings a star-pose avatar's arms down to the rest pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gaussians.core.geometry import shortest_arc
from gaussians.core.skinning import posed_heads
from gaussians.core.types import Rig
from gaussians.motion.base import Motion, forward_kinematics

__all__ = ["POSE_HYPOTHESES", "hypothesis_rotations", "posed_rig", "RebasedMotion", "rebase_motion", "classify_pose"]

#: The canonical-pose hypotheses, in the order they are tried.
POSE_HYPOTHESES = ("t", "a", "star", "da")

# (arm elevation above horizontal [deg], leg abduction from vertical [deg] or None = rest)
_TARGETS = {"t": (0.0, None), "a": (-45.0, None), "da": (0.0, 30.0), "star": (0.0, 45.0)}

_ARMS = {"Left": ("LeftArm", "LeftForeArm", "LeftHand"), "Right": ("RightArm", "RightForeArm", "RightHand")}
_LEGS = {"Left": ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"),
         "Right": ("RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")}


def _locals_from_globals(rig: Rig, q: np.ndarray) -> np.ndarray:
    out = np.empty_like(q)
    for j, p in enumerate(rig.parents):
        out[j] = q[j] if p < 0 else q[p].T @ q[j]
    return out


def hypothesis_rotations(rig: Rig, name: str) -> np.ndarray:
    """Local joint rotations (J, 3, 3), float64, that put ``rig`` (Anny ``cmu_mb`` names) in pose ``name``.

    Raises:
        ValueError: for an unknown name or a rig without the arm and leg joints.
    """
    if name not in _TARGETS:
        raise ValueError(f"pose hypothesis must be one of {list(POSE_HYPOTHESES)}, got {name!r}")
    needed = [j for chain in (*_ARMS.values(), *_LEGS.values()) for j in chain]
    missing = [j for j in needed if j not in rig.joint_names]
    if missing:
        raise ValueError(f"pose hypotheses need the Anny cmu_mb joints; the rig lacks {missing}")
    arm_deg, leg_deg = _TARGETS[name]
    heads = rig.heads.astype(np.float64)
    q = np.tile(np.eye(3), (len(rig), 1, 1))

    def parent_q(j: int) -> np.ndarray:
        p = rig.parents[j]
        return q[p] if p >= 0 else np.eye(3)

    def propagate() -> None:  # globals of joints not set explicitly follow their parents
        for j, p in enumerate(rig.parents):
            if p >= 0 and j not in fixed:
                q[j] = q[p] @ local_of.get(j, np.eye(3))

    fixed: set[int] = set()
    local_of: dict[int, np.ndarray] = {}
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        e = np.radians(arm_deg)
        arm_dir = np.array([sign * np.cos(e), np.sin(e), 0.0])
        upper, fore, hand = (rig.index(n) for n in _ARMS[side])
        for j, child in ((upper, fore), (fore, hand)):
            propagate()
            d = parent_q(j) @ (heads[child] - heads[j])
            q[j] = shortest_arc(d, arm_dir) @ parent_q(j)
            fixed.add(j)
        if leg_deg is not None:
            a = np.radians(leg_deg)
            leg_dir = np.array([sign * np.sin(a), -np.cos(a), 0.0])
            thigh, shin, foot, _ = (rig.index(n) for n in _LEGS[side])
            for j, child in ((thigh, shin), (shin, foot)):
                propagate()
                d = parent_q(j) @ (heads[child] - heads[j])
                q[j] = shortest_arc(d, leg_dir) @ parent_q(j)
                fixed.add(j)
            q[foot] = np.eye(3)  # flat on the ground, as at rest
            fixed.add(foot)
    propagate()
    return _locals_from_globals(rig, q)


def classify_pose(rig: Rig, local_rotations: np.ndarray) -> tuple[str, dict[str, float]]:
    """The hypothesis nearest to a pose, and the pose's arm elevation and leg abduction [deg].

    Measured on the posed bone directions: mean upper-arm elevation above horizontal and mean thigh
    angle out from vertical (frontal plane), compared with each hypothesis' values (arm error plus
    leg error, the rest's leg angle standing in for ``t`` and ``a``).
    """
    def angles(rot: np.ndarray) -> tuple[float, float]:
        posed = posed_heads(rig.heads, forward_kinematics(rig, rot))
        arm, leg = [], []
        for side, sign in (("Left", 1.0), ("Right", -1.0)):
            u, f, _ = (rig.index(n) for n in _ARMS[side])
            d = posed[f] - posed[u]
            arm.append(np.degrees(np.arctan2(d[1], sign * d[0])))
            t, k, _, _ = (rig.index(n) for n in _LEGS[side])
            d = posed[k] - posed[t]
            leg.append(np.degrees(np.arctan2(sign * d[0], -d[1])))
        return float(np.mean(arm)), float(np.mean(leg))

    arm, leg = angles(local_rotations)
    _, rest_leg = angles(np.tile(np.eye(3), (len(rig), 1, 1)))
    scores = {}
    for name, (arm_deg, leg_deg) in _TARGETS.items():
        scores[name] = abs(arm - arm_deg) + abs(leg - (rest_leg if leg_deg is None else leg_deg))
    best = min(scores, key=scores.get)
    return best, {"arm_elevation_deg": arm, "leg_abduction_deg": leg, **{f"distance_{k}_deg": v for k, v in scores.items()}}


def posed_rig(rig: Rig, canonical_pose: np.ndarray) -> Rig:
    """The rig moved by skinning transforms ``canonical_pose`` (J, 4, 4): frames ``C_j @ rest_j``, tails ``C_j tail_j``."""
    c = np.asarray(canonical_pose, np.float64)
    if c.shape != (len(rig), 4, 4):
        raise ValueError(f"canonical_pose must have shape ({len(rig)}, 4, 4), got {c.shape}")
    rest = c @ rig.rest_transforms.astype(np.float64)
    tails = np.einsum("jab,jb->ja", c[:, :3, :3], rig.tails.astype(np.float64)) + c[:, :3, 3]
    return Rig(list(rig.joint_names), rig.parents.copy(), rest.astype(np.float32), tails.astype(np.float32))


@dataclass(eq=False)
class RebasedMotion(Motion):
    """A rest-rig motion played on an avatar whose Gaussians are in ``canonical_pose``: ``S(t) C^-1``.

    ``meta`` and ``driven`` (when the motion has them) are passed through.
    """

    motion: Motion
    canonical_pose: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = np.asarray(self.canonical_pose, np.float64)
        if c.shape != (self.motion.num_joints, 4, 4):
            raise ValueError(f"canonical_pose must have shape ({self.motion.num_joints}, 4, 4), got {c.shape}")
        self._inverse = np.linalg.inv(c)
        self.num_joints = self.motion.num_joints
        self.duration_s = self.motion.duration_s
        self.meta = dict(getattr(self.motion, "meta", {}) or {}, **self.meta)

    def sample(self, times) -> np.ndarray:
        s = self.motion.sample(times).astype(np.float64)
        return (s @ self._inverse).astype(np.float32)

    def skinning_transforms(self, t: float) -> np.ndarray:
        return self.sample([t])[0]

    def driven(self, t: float) -> bool:
        inner = getattr(self.motion, "driven", None)
        return True if inner is None else bool(inner(t))


def rebase_motion(motion: Motion, canonical_pose: np.ndarray | None) -> Motion:
    """``motion`` unchanged when ``canonical_pose`` is None, else ``RebasedMotion(motion, canonical_pose)``."""
    return motion if canonical_pose is None else RebasedMotion(motion, np.asarray(canonical_pose, np.float64))
