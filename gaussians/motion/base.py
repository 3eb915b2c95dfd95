"""Motions: per-joint skinning transforms ``S(t)`` of shape (J, 4, 4) for any time.

Forward kinematics with rotations about the joints' rest heads, axes in canonical WORLD coordinates
(y up, the avatar faces +z, its left is +x)::

    S_root = T(root_offset) @ RotAbout(h_root, R_root)
    S_j    = S_parent(j) @ RotAbout(h_j, R_j),      RotAbout(h, R) = T(h) R T(-h)

So ``R_j`` is the rotation of joint j relative to its parent, written as if the avatar stood in its
rest pose: "rotate the right hip by -70 deg about world x" swings the right leg forward.
Conventions for the CMU rig: about +x, a negative angle flexes a hip forward (foot to +z) or swings
an arm forward, a positive angle bends a knee (foot to -z) or points the toes down; about +z, a
positive angle raises the left arm sideways, a negative one the right arm.

Bone lengths are preserved: ``S_j h_j = S_parent h_j`` and every ``S`` is rigid.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from gaussians.core.geometry import matrix_from_quat, quat_from_axis_angle, quat_multiply, quat_slerp, rot_about
from gaussians.core.skinning import posed_heads
from gaussians.core.types import Rig

__all__ = [
    "Motion",
    "KeyframedMotion",
    "forward_kinematics",
    "joint_rotations",
    "KickContact",
    "kick_contact",
    "kick_contact_point",
]

logger = logging.getLogger(__name__)

JointSpec = Mapping[str, "tuple[Sequence[float], float] | Sequence[tuple[Sequence[float], float]]"]


class Motion(ABC):
    """A motion of a rig: skinning transforms at any time (held constant outside [0, duration])."""

    num_joints: int
    duration_s: float

    @abstractmethod
    def skinning_transforms(self, t: float) -> np.ndarray:
        """Skinning transforms at time ``t`` [s], shape (J, 4, 4), float32."""

    def sample(self, times: Sequence[float] | np.ndarray) -> np.ndarray:
        """Skinning transforms at several times [s], shape (T, J, 4, 4), float32."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if len(times) == 0:
            return np.zeros((0, self.num_joints, 4, 4), np.float32)
        return np.stack([self.skinning_transforms(float(t)) for t in times]).astype(np.float32)


def _fk64(rig: Rig, rotations: np.ndarray, root_offset: np.ndarray) -> np.ndarray:
    heads = rig.heads.astype(np.float64)
    local = rot_about(heads, rotations)  # (..., J, 4, 4)
    s = np.empty_like(local)
    for j, p in enumerate(rig.parents):  # joints in topological order (<= ~100)
        if p < 0:
            s[..., j, :, :] = local[..., j, :, :]
            s[..., j, :3, 3] += root_offset
        else:
            s[..., j, :, :] = s[..., p, :, :] @ local[..., j, :, :]
    return s


def forward_kinematics(rig: Rig, local_rotations: np.ndarray, root_offset: np.ndarray | None = None) -> np.ndarray:
    """Skinning transforms from per-joint rotations about the rest heads (world axes).

    Args:
        rig: The skeleton.
        local_rotations: ``R_j`` per joint, shape (..., J, 3, 3).
        root_offset: Root translation [m], shape (..., 3); zero when None.

    Returns:
        Skinning transforms ``S``, shape (..., J, 4, 4), float32 (computed in float64).
    """
    r = np.asarray(local_rotations, dtype=np.float64)
    if r.shape[-3:] != (len(rig), 3, 3):
        raise ValueError(f"local_rotations must have shape (..., {len(rig)}, 3, 3), got {r.shape}")
    off = np.zeros(r.shape[:-3] + (3,)) if root_offset is None else np.broadcast_to(np.asarray(root_offset, np.float64), r.shape[:-3] + (3,))
    return _fk64(rig, r, off).astype(np.float32)


def _spec_quat(rig: Rig, spec: JointSpec, where: str) -> np.ndarray:
    """Quaternions (J, 4) of ``{joint: (axis, deg)}`` or ``{joint: [(axis, deg), ...]}`` (applied in order)."""
    q = np.zeros((len(rig), 4))
    q[:, 0] = 1.0
    for name, value in spec.items():
        if name not in rig.joint_names:
            raise ValueError(f"{where}: joint must be one of {rig.joint_names}, got {name!r}")
        single = len(value) == 2 and isinstance(value[1], (int, float, np.integer, np.floating))
        items = [value] if single else list(value)
        j = rig.index(name)
        for axis, deg in items:
            axis = np.asarray(axis, dtype=np.float64)
            if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) == 0:
                raise ValueError(f"{where}: axis of {name!r} must be a non-zero 3-vector, got {axis.tolist()}")
            if not np.isfinite(deg):
                raise ValueError(f"{where}: angle of {name!r} must be finite degrees, got {deg}")
            q[j] = quat_multiply(quat_from_axis_angle(axis, np.deg2rad(deg)), q[j])
    return q


def joint_rotations(rig: Rig, spec: JointSpec) -> np.ndarray:
    """Per-joint rotation matrices from ``{joint_name: (axis_xyz, angle_deg)}`` (others identity).

    A value may also be a list of ``(axis, angle_deg)`` applied in order (first one first).

    Returns:
        Rotations, shape (J, 3, 3), float64.
    """
    return matrix_from_quat(_spec_quat(rig, spec, "joint_rotations"))


@dataclass(eq=False)
class KeyframedMotion(Motion):
    """Keyframed joint rotations + root offset, interpolated, then forward kinematics.

    Args:
        rig: The skeleton.
        keyframes: ``[(time_s, {joint_name: (axis_xyz, angle_deg), ...}, root_offset_m), ...]`` with
            strictly increasing times; joints not named are at rest (identity). ``root_offset_m``
            is a 3-vector [m] (or None for zero).
        interpolation: ``"slerp"`` (rotations slerped, root lerped, per segment) or
            ``"catmull_rom"`` (C1 spline through the keys: Barry-Goldman pyramid of slerps /
            lerps, so velocities are continuous across keyframes). Both hit the keys exactly.
        meta: Free-form information (e.g. the kick side), kept for callers.

    The motion starts at the first keyframe time, ``duration_s`` is the last keyframe time; poses
    are held before the first and after the last keyframe.
    """

    rig: Rig
    keyframes: list
    interpolation: str = "slerp"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.interpolation not in ("slerp", "catmull_rom"):
            raise ValueError(f"interpolation must be 'slerp' or 'catmull_rom', got {self.interpolation!r}")
        if len(self.keyframes) == 0:
            raise ValueError("keyframes must contain at least one (time_s, joints, root_offset_m), got none")
        times, quats, roots = [], [], []
        for i, key in enumerate(self.keyframes):
            if len(key) != 3:
                raise ValueError(f"keyframes[{i}] must be (time_s, joints, root_offset_m), got {len(key)} items")
            t, spec, root = key
            quats.append(_spec_quat(self.rig, spec, f"keyframes[{i}]"))
            root = np.zeros(3) if root is None else np.asarray(root, dtype=np.float64)
            if root.shape != (3,) or not np.all(np.isfinite(root)):
                raise ValueError(f"keyframes[{i}] root_offset_m must be a finite 3-vector, got {root.tolist()}")
            roots.append(root)
            times.append(float(t))
        self._times = np.asarray(times)
        if not np.all(np.isfinite(self._times)) or np.any(np.diff(self._times) <= 0):
            raise ValueError(f"keyframe times must be finite and strictly increasing, got {self._times.tolist()}")
        q = np.stack(quats)  # (K, J, 4)
        for k in range(1, len(q)):  # same hemisphere as the previous key
            flip = np.sum(q[k] * q[k - 1], axis=-1) < 0
            q[k][flip] *= -1
        self._quats = q
        self._roots = np.stack(roots)
        self.num_joints = len(self.rig)
        self.duration_s = float(self._times[-1])

    # -- interpolation -------------------------------------------------------------------------
    def _padded(self):
        t, q, r = self._times, self._quats, self._roots
        if len(t) == 1:
            return np.array([t[0] - 1, t[0], t[0] + 1, t[0] + 2]), np.repeat(q, 4, 0), np.repeat(r, 4, 0)
        tp = np.concatenate([[2 * t[0] - t[1]], t, [2 * t[-1] - t[-2]]])
        return tp, np.concatenate([q[:1], q, q[-1:]]), np.concatenate([r[:1], r, r[-1:]])

    def local_state(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated joint quaternions (T, J, 4) and root offsets (T, 3) at ``times`` [s]."""
        times = np.clip(np.asarray(times, dtype=np.float64).reshape(-1), self._times[0], self._times[-1])
        k = len(self._times)
        if k == 1:
            return np.repeat(self._quats, len(times), 0), np.repeat(self._roots, len(times), 0)
        i = np.clip(np.searchsorted(self._times, times, side="right") - 1, 0, k - 2)
        if self.interpolation == "slerp":
            t0, t1 = self._times[i], self._times[i + 1]
            u = (times - t0) / (t1 - t0)
            q = quat_slerp(self._quats[i], self._quats[i + 1], np.repeat(u[:, None], self.num_joints, 1))
            r = self._roots[i] + u[:, None] * (self._roots[i + 1] - self._roots[i])
            return q, r
        tp, qp, rp = self._padded()
        j = i + 1  # index of the segment start in the padded arrays
        t0, t1, t2, t3 = tp[j - 1], tp[j], tp[j + 1], tp[j + 2]
        q0, q1, q2, q3 = qp[j - 1], qp[j], qp[j + 1], qp[j + 2]
        r0, r1, r2, r3 = rp[j - 1], rp[j], rp[j + 1], rp[j + 2]
        nj = self.num_joints

        def w(a, b):  # parameter of times in [a, b], shape (T,)
            return (times - a) / (b - a)

        def qs(a, b, u):  # no shortest-arc flips inside the pyramid (they would be jumps)
            return quat_slerp(a, b, np.repeat(u[:, None], nj, 1), shortest=False)

        def rl(a, b, u):
            return a + u[:, None] * (b - a)

        a1, a2, a3 = qs(q0, q1, w(t0, t1)), qs(q1, q2, w(t1, t2)), qs(q2, q3, w(t2, t3))
        b1, b2 = qs(a1, a2, w(t0, t2)), qs(a2, a3, w(t1, t3))
        q = qs(b1, b2, w(t1, t2))
        ra1, ra2, ra3 = rl(r0, r1, w(t0, t1)), rl(r1, r2, w(t1, t2)), rl(r2, r3, w(t2, t3))
        r = rl(rl(ra1, ra2, w(t0, t2)), rl(ra2, ra3, w(t1, t3)), w(t1, t2))
        return q, r

    # -- Motion API ----------------------------------------------------------------------------
    def sample(self, times) -> np.ndarray:
        """Skinning transforms at ``times`` [s], shape (T, J, 4, 4), float32 (vectorised)."""
        q, r = self.local_state(times)
        return _fk64(self.rig, matrix_from_quat(q), r).astype(np.float32)

    def skinning_transforms(self, t: float) -> np.ndarray:
        """Skinning transforms at time ``t`` [s], shape (J, 4, 4), float32."""
        return self.sample([t])[0]

    def joint_positions(self, times) -> np.ndarray:
        """Posed joint heads [m] at ``times``, shape (T, J, 3), float64."""
        q, r = self.local_state(times)
        return posed_heads(self.rig.heads, _fk64(self.rig, matrix_from_quat(q), r))


@dataclass(frozen=True)
class KickContact:
    """Where and when the kicking foot is fastest.

    Attributes:
        point: Position [m] of the toe joint head (ball of the foot) at peak speed, shape (3,), float32.
        velocity: Its velocity [m/s] then, shape (3,), float32.
        time_s: The time of peak speed [s].
        joint: The joint tracked (e.g. ``"RightToeBase"``).
    """

    point: np.ndarray
    velocity: np.ndarray
    time_s: float
    joint: str

    def ball_center(self, radius_m: float, on_ground: bool = True) -> np.ndarray:
        """Where to put a ball of radius ``radius_m`` [m] so the foot hits it at full speed.

        ``on_ground``: resting on the floor, its back at the contact point,
        ``(x, radius, z + radius)``; otherwise ``point + radius * velocity / |velocity|``.
        Returns shape (3,), float32.
        """
        if not radius_m > 0:
            raise ValueError(f"radius_m must be > 0, got {radius_m}")
        p = self.point.astype(np.float64)
        if on_ground:
            return np.array([p[0], radius_m, p[2] + radius_m], np.float32)
        v = self.velocity.astype(np.float64)
        return (p + radius_m * v / max(np.linalg.norm(v), 1e-9)).astype(np.float32)


def kick_contact(rig: Rig, motion: Motion, joint: str | None = None, fps: float = 480.0) -> KickContact:
    """Find the kicking foot's peak-speed instant by sampling the motion.

    Args:
        rig: The skeleton the motion drives.
        motion: The kick (``meta["toe_joint"]`` names the joint) or any motion.
        joint: Joint to track; by default the motion's toe joint, else whichever ``*ToeBase`` of
            the rig reaches the higher peak speed.
        fps: Sampling rate [1/s] of the central differences.

    Returns:
        The contact (see ``KickContact``). To kick a ball of radius ``r``, put its centre at
        ``point + r * velocity / |velocity|`` (its back surface then sits at the point the foot
        passes at full speed).
    """
    meta = getattr(motion, "meta", {}) or {}
    candidates = [joint] if joint else ([meta["toe_joint"]] if "toe_joint" in meta else [n for n in rig.joint_names if n.endswith("ToeBase")])
    if not candidates:
        raise ValueError(f"joint must be given for a rig without *ToeBase joints, got joints {rig.joint_names}")
    n = max(3, int(np.ceil(motion.duration_s * fps)) + 1)
    times = np.linspace(0.0, motion.duration_s, n)
    heads = posed_heads(rig.heads, motion.sample(times))  # (T, J, 3)
    best = None
    for name in candidates:
        j = rig.index(name)
        vel = np.gradient(heads[:, j], times, axis=0)
        speed = np.linalg.norm(vel, axis=1)
        i = int(np.argmax(speed))
        if best is None or speed[i] > best[0]:
            best = (speed[i], heads[i, j], vel[i], times[i], name)
    _, point, vel, t, name = best
    return KickContact(point.astype(np.float32), vel.astype(np.float32), float(t), name)


def kick_contact_point(rig: Rig, motion: Motion) -> np.ndarray:
    """Position [m] of the kicking toe joint (ball of the foot) when its speed peaks, shape (3,), float32.

    Computed from the motion itself (``kick_contact``); the ball should sit there (touching it),
    e.g. centre at ``point + radius * direction of the foot's velocity``.
    """
    return kick_contact(rig, motion).point
