"""Kinematic driving of avatars: per-bone Kabsch, incremental target pose, LBS, kinematic velocity.

Once per frame ``f`` (all bones of all avatars in a handful of launches, no host round trip):

1. Kabsch per joint on its bone particles: the rigid transform ``T_j`` mapping the canonical
   bone particles to their current simulated positions, its rotation kept within
   ``max_bone_deviation_deg`` of the rotation commanded for the frame just simulated.
2. Joints without bone particles take their target pose relative to their parent's estimate; a
   child joint with bone particles keeps its recovered rotation but is re-attached at its pivot to
   its parent (when the rig gives the pivots), so the recovered skeleton stays connected.
3. The target motion's incremental transform is applied in each joint's canonical frame:
   ``T_j' = T_j @ S_j(f)^-1 @ S_j(f + 1)``.
4. LBS of the driven particles under ``T`` and ``T'``; ``v_k = (x' - (1 - a) x_kin - a x_sim) / frame_dt``;
   the particle velocity gets ``v += v_k,new - v_k,old`` so the physical response so far is kept.

Optionally (``substep_velocity``, the solver's ``kinematic_interpolation="substep"``) ``v_k`` is
renewed before every substep from transforms interpolated between ``T`` and ``T'`` (rotation
slerped about each joint's pivot), so it varies within the frame and limbs follow arcs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import warp as wp

from gaussians.core.skinning import lbs_numpy  # the NumPy LBS reference, shared with asset preparation

from ._kernels import kinematics as K

__all__ = ["KinematicRig", "KinematicDriver", "kabsch_numpy", "lbs_numpy", "rig_root_position"]


@dataclass
class KinematicRig:
    """What the driver needs of one avatar (host arrays; joint indices local to the avatar).

    Attributes:
        driven_particles: Global indices of the avatar's particles, shape (D,), int32.
        canonical: Their canonical positions [m], shape (D, 3), float32.
        skin_indices: Top-k joint indices, shape (D, k), int32.
        skin_weights: Weights, shape (D, k), float32.
        parents: Parent joint per joint (-1 root), topological order, shape (J,), int32.
        bone_particles: Rows of ``driven_particles`` (0..D-1) that are bone particles, shape (B,), int32.
        bone_joints: Joint of each bone particle, shape (B,), int32.
        targets: Target skinning transforms per frame, shape (T + 1, J, 4, 4), float32; frame ``f``
            is simulated from ``targets[f]`` toward ``targets[f + 1]``.
        heads: Canonical joint pivots [m], shape (J, 3), float32, or None. When given, each child
            joint's recovered transform is re-attached at its pivot to its parent's, so the skeleton
            cannot come apart (only the root's translation comes from its bone particles).
        kinematic_scale: Fraction of the commanded change of velocity each driven particle receives (the
            kinematic grid keeps the full commanded motion, so a lag becomes stress), shape (D,), float32,
            in [0, 1] (1 - attenuation; None = 1): a soft region driven weakly follows by stress.
    """

    driven_particles: np.ndarray
    canonical: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    parents: np.ndarray
    bone_particles: np.ndarray
    bone_joints: np.ndarray
    targets: np.ndarray
    heads: np.ndarray | None = None
    kinematic_scale: np.ndarray | None = None

    def __post_init__(self) -> None:
        d = len(self.driven_particles)
        j = len(self.parents)
        if self.canonical.shape != (d, 3):
            raise ValueError(f"canonical must have shape ({d}, 3), got {self.canonical.shape}")
        if self.skin_indices.shape[0] != d or self.skin_weights.shape != self.skin_indices.shape:
            raise ValueError(f"skin_indices/weights must have shape ({d}, k), got {self.skin_indices.shape} / {self.skin_weights.shape}")
        if self.targets.ndim != 4 or self.targets.shape[1:] != (j, 4, 4) or len(self.targets) < 2:
            raise ValueError(f"targets must have shape (T + 1 >= 2, {j}, 4, 4), got {self.targets.shape}")
        if len(self.bone_particles) != len(self.bone_joints):
            raise ValueError("bone_particles and bone_joints must have the same length")
        if np.any((self.skin_indices < 0) | (self.skin_indices >= j)):
            raise ValueError(f"skin_indices must lie in [0, {j - 1}]")
        if self.kinematic_scale is not None and (self.kinematic_scale.shape != (d,) or np.any(
                (self.kinematic_scale < 0) | (self.kinematic_scale > 1))):
            raise ValueError(f"kinematic_scale must have shape ({d},) with values in [0, 1]")
        if self.heads is not None and self.heads.shape != (j, 3):
            raise ValueError(f"heads must have shape ({j}, 3) or be None, got {self.heads.shape}")

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    @property
    def num_frames(self) -> int:
        """Frames that can be simulated (targets has one more entry)."""
        return len(self.targets) - 1


def _per_rig(value: float | Sequence[float], count: int, name: str) -> list[float]:
    """``value`` as one float per rig: a number for all ``count`` rigs, or a sequence of ``count``."""
    if isinstance(value, (int, float, np.floating, np.integer)):
        return [float(value)] * count
    values = [float(v) for v in value]
    if len(values) != count:
        raise ValueError(f"{name} must be a number or one per rig ({count}), got {len(values)} values")
    return values


def _one_or_all(values: list[float]):
    """The single value when all are equal, else the list (for messages)."""
    return values[0] if len(set(values)) == 1 else values


class KinematicDriver:
    """Device-side Kabsch + LBS for any number of avatars at once (joints concatenated)."""

    def __init__(self, rigs: list[KinematicRig], frame_dt: float, pose_recovery_alpha: float, device,
                 max_bone_deviation_deg: float = 10.0, bone_pose_recovery_alpha: float | None = None,
                 pose_tracking_gain: float | Sequence[float] = 0.0,
                 response_damping: float | Sequence[float] = 0.0, analytic_gradient: bool = False) -> None:
        """``pose_recovery_alpha`` applies to every driven particle, ``bone_pose_recovery_alpha``
        (None = the same) to bone particles; ``pose_tracking_gain`` in [0, 1] is the fraction of the
        recovered skeleton's deviation from the target pose removed per frame; ``response_damping``
        in [0, 1) the fraction of a driven particle's physical response ``v - v_k`` removed per frame.
        Each of the two is one number for every rig or a sequence of one per rig (``len(rigs)``): a
        stiff and a compliant avatar in one scene. ``analytic_gradient``: each frame's update also writes
        ``state.kinematic_C``, the skinned motion's gradient from the bones (``SolverOptions.kinematic_gradient``)."""
        self.analytic_gradient = bool(analytic_gradient)
        self._no_gradient = wp.zeros(1, dtype=wp.mat33, device=device)  # the kernel's unused arrays without it
        tracking = _per_rig(pose_tracking_gain, len(rigs), "pose_tracking_gain")
        damping = _per_rig(response_damping, len(rigs), "response_damping")
        if not all(0.0 <= g <= 1.0 for g in tracking):
            raise ValueError(f"pose_tracking_gain must lie in [0, 1], got {_one_or_all(tracking)}")
        if not all(0.0 <= b < 1.0 for b in damping):
            raise ValueError(f"response_damping must lie in [0, 1), got {_one_or_all(damping)}")
        #: Per-rig ``(pose_tracking_gain, response_damping)`` (host floats; the kernels read the arrays below).
        self.servo_gains = list(zip(tracking, damping))
        self.device = device
        self.frame_dt = float(frame_dt)
        self.max_deviation_rad = float(np.radians(max_bone_deviation_deg)) if max_bone_deviation_deg else 0.0
        self.num_frames = min(r.num_frames for r in rigs)
        offsets = np.cumsum([0] + [r.num_joints for r in rigs])
        self.joint_offsets = offsets
        self.num_joints = int(offsets[-1])
        p_off = np.cumsum([0] + [len(r.driven_particles) for r in rigs])

        parents = np.concatenate([np.where(r.parents >= 0, r.parents + o, -1) for r, o in zip(rigs, offsets)])
        skin_idx = np.concatenate([r.skin_indices + o for r, o in zip(rigs, offsets)]).astype(np.int32)
        skin_w = np.concatenate([r.skin_weights for r in rigs]).astype(np.float32)
        canonical = np.concatenate([r.canonical for r in rigs]).astype(np.float32)
        driven = np.concatenate([r.driven_particles for r in rigs]).astype(np.int32)
        bone_rows = np.concatenate([r.bone_particles + po for r, po in zip(rigs, p_off)]).astype(np.int64)
        bone_joint = np.concatenate([r.bone_joints + o for r, o in zip(rigs, offsets)]).astype(np.int32)
        targets = np.concatenate([r.targets[: self.num_frames + 1] for r in rigs], axis=1).astype(np.float32)
        self.attach_to_parent = all(r.heads is not None for r in rigs)
        heads = np.concatenate([r.heads if r.heads is not None else np.zeros((r.num_joints, 3)) for r in rigs])

        counts = np.bincount(bone_joint, minlength=self.num_joints).astype(np.int32)
        bone_canonical = canonical[bone_rows]
        centroid = np.zeros((self.num_joints, 3), np.float64)
        np.add.at(centroid, bone_joint, bone_canonical)
        centroid /= np.maximum(counts, 1)[:, None]

        alpha = np.full(len(driven), pose_recovery_alpha, np.float32)
        if bone_pose_recovery_alpha is not None:
            alpha[bone_rows] = bone_pose_recovery_alpha
        if np.any((alpha < 0) | (alpha > 1)):
            raise ValueError(f"pose recovery alphas must lie in [0, 1], got {np.unique(alpha)}")

        scale = np.concatenate([r.kinematic_scale if r.kinematic_scale is not None else np.ones(len(r.driven_particles))
                                for r in rigs]).astype(np.float32)

        dev = device
        #: Fraction of the recovered pose's deviation removed per frame, per joint (its rig's), shape (J_total,).
        self.tracking_gain = wp.array(np.repeat(np.array(tracking, np.float32), [r.num_joints for r in rigs]),
                                      dtype=float, device=dev)
        #: Fraction of the physical response removed per frame, per driven particle (its rig's), shape (D,).
        self.response_damping = wp.array(np.repeat(np.array(damping, np.float32), np.diff(p_off)), dtype=float,
                                         device=dev)
        self.alpha = wp.array(alpha, dtype=float, device=dev)
        self.kinematic_scale = wp.array(scale, dtype=float, device=dev)
        self.parents = wp.array(parents.astype(np.int32), dtype=int, device=dev)
        self.heads = wp.array(heads.astype(np.float32), dtype=wp.vec3, device=dev)
        self.skin_indices = wp.array(skin_idx, dtype=int, device=dev)
        self.skin_weights = wp.array(skin_w, dtype=float, device=dev)
        self.canonical = wp.array(canonical, dtype=wp.vec3, device=dev)
        self.driven = wp.array(driven, dtype=int, device=dev)
        self.bone_particle = wp.array(driven[bone_rows], dtype=int, device=dev)
        self.bone_joint = wp.array(bone_joint, dtype=int, device=dev)
        self.bone_canonical = wp.array(bone_canonical, dtype=wp.vec3, device=dev)
        self.counts = wp.array(counts, dtype=int, device=dev)
        self.canonical_centroid = wp.array(centroid.astype(np.float32), dtype=wp.vec3, device=dev)
        self.targets = wp.array(targets, dtype=wp.mat44, device=dev)
        self.targets_host = targets
        self.sums = wp.zeros(self.num_joints, dtype=wp.vec3, device=dev)
        self.covariance = wp.zeros(self.num_joints, dtype=wp.mat33, device=dev)
        self.estimated = wp.array(targets[0], dtype=wp.mat44, device=dev)
        #: Per-joint transforms recovered at the start of the latest frame, shape (J_total,) mat44.
        self.current = wp.array(targets[0], dtype=wp.mat44, device=dev)
        #: Per-joint transforms the latest frame drives toward.
        self.following = wp.array(targets[0], dtype=wp.mat44, device=dev)
        #: The recovered skeleton pulled toward the target by the tracking gain (scratch of ``K.next_pose``).
        self.tracked = wp.array(targets[0], dtype=wp.mat44, device=dev)

        # Per-substep interpolation: each joint's pivot (canonical head, else the skin-weighted
        # centroid of the particles it drives, else its bone particles' centroid), the transforms
        # at a substep's start and end, and the pose-recovery velocity held over the frame.
        weight = np.zeros(self.num_joints, np.float64)
        weighted = np.zeros((self.num_joints, 3), np.float64)
        np.add.at(weight, skin_idx.reshape(-1), skin_w.reshape(-1))
        np.add.at(weighted, skin_idx.reshape(-1), (skin_w[:, :, None] * canonical[:, None, :]).reshape(-1, 3))
        pivots = np.where(weight[:, None] > 0, weighted / np.maximum(weight, 1e-30)[:, None], centroid)
        has_head = np.concatenate([np.full(r.num_joints, r.heads is not None) for r in rigs])
        pivots[has_head] = heads[has_head]
        self.pivots = wp.array(pivots.astype(np.float32), dtype=wp.vec3, device=dev)
        self.substep_start = wp.array(targets[0], dtype=wp.mat44, device=dev)
        self.substep_end = wp.array(targets[0], dtype=wp.mat44, device=dev)
        self.recovery_velocity = wp.zeros(len(driven), dtype=wp.vec3, device=dev)

    def estimate_bones(self, x: wp.array, commanded: wp.array | None = None) -> None:
        """Kabsch per joint of positions ``x`` [m] (shape (P,), wp.vec3) into ``self.estimated`` (joints
        with < 3 bone particles are left as they are).

        Each rotation is kept within ``max_bone_deviation_deg`` of what the previous frame commanded
        (``commanded``, shape (J,), wp.mat44; None = ``self.following``), so a bone whose few
        particles an impact scattered cannot flip.
        """
        commanded = self.following if commanded is None else commanded
        nb = self.bone_particle.shape[0]
        dev = self.device
        self.sums.zero_()
        self.covariance.zero_()
        if nb == 0:
            return
        wp.launch(K.bone_sums, nb, inputs=[x, self.bone_particle, self.bone_joint, self.sums], device=dev)
        wp.launch(K.bone_covariance, nb, inputs=[x, self.bone_particle, self.bone_joint, self.bone_canonical,
                                                  self.canonical_centroid, self.sums, self.counts, self.covariance], device=dev)
        wp.launch(K.kabsch_solve, self.num_joints, inputs=[self.covariance, self.sums, self.counts,
                                                            self.canonical_centroid, commanded,
                                                            self.max_deviation_rad, self.estimated], device=dev)

    def _buffers(self, state, control) -> tuple[wp.array, wp.array, wp.array, wp.array]:
        """``(targets, current, following, recovery_velocity)``: from ``state.bone_transforms`` and
        ``control`` (a ``sim.solver.Control``) where given, else this driver's own arrays (which the
        solver's state and control share)."""
        current = getattr(state, "bone_transforms", None)
        current = self.current if current is None else current
        if control is None or control.bone_targets is None:
            return self.targets, current, self.following, self.recovery_velocity
        return control.targets, current, control.bone_targets, control.recovery_velocity

    def update(self, frame: int, state, control=None) -> None:
        """The once-per-frame kinematic update for frame ``frame`` (see the module docstring): reads
        ``state.x``, writes ``state.v``, ``state.kinematic_velocity``, the recovered transforms
        (``state.bone_transforms``) and the frame's targets (``control``); see ``_buffers``."""
        if not 0 <= frame < self.num_frames:
            raise ValueError(f"frame must lie in [0, {self.num_frames - 1}] (the motion's sampled frames), got {frame}")
        dev = self.device
        targets, current, following, recovery = self._buffers(state, control)
        self.estimate_bones(state.x, following)
        wp.launch(K.next_pose, 1, inputs=[self.estimated, self.counts, self.parents, self.heads,
                                          int(self.attach_to_parent), self.tracking_gain, targets, frame,
                                          self.num_joints,
                                          current, self.tracked, following], device=dev)
        wp.launch(K.kinematic_velocity_update, self.driven.shape[0], inputs=[
            current, following, self.driven, self.canonical, self.skin_indices, self.skin_weights,
            self.alpha, self.kinematic_scale, self.response_damping, 1.0 / self.frame_dt, state.x, state.v, state.kinematic_velocity,
            recovery, int(self.analytic_gradient), *((state.kinematic_C, state.C) if self.analytic_gradient else
                                                     (self._no_gradient, self._no_gradient))], device=dev)

    def substep_velocity(self, state, index: int, count: int, dt: float, control=None) -> None:
        """Renew ``v_k`` for substep ``index`` of ``count`` (of ``dt`` seconds) in the frame last
        ``update``d: the LBS displacement between the joints' transforms interpolated at
        ``index / count`` and ``(index + 1) / count`` of the way from ``current`` to ``following``
        (``K.interpolate_transforms``: parent first, each child's local motion about its pivot),
        over ``dt``, plus the frame's pose-recovery velocity; ``v += v_k,new - v_k,old``. Over the
        frame the displacements sum to the frame's ``v_k`` times ``frame_dt``. Two launches, no host
        synchronisation (graph-capturable)."""
        dev = self.device
        _, current, following, recovery = self._buffers(state, control)
        wp.launch(K.interpolate_transforms, 1, inputs=[
            current, following, self.parents, self.pivots, self.num_joints, float(index) / count,
            float(index + 1) / count, self.substep_start, self.substep_end], device=dev)
        wp.launch(K.kinematic_velocity_substep, self.driven.shape[0], inputs=[
            self.substep_start, self.substep_end, self.driven, self.canonical, self.skin_indices, self.skin_weights,
            self.kinematic_scale, recovery, 1.0 / dt, state.v, state.kinematic_velocity], device=dev)


# ------------------------------------------------------------------------------ NumPy references


def rig_root_position(rig: "KinematicRig", transforms: np.ndarray | None, x: np.ndarray) -> np.ndarray:
    """World position [m] of ``rig``'s root joint, shape (3,), float64.

    The root's bone transform (``transforms``, the rig's (J, 4, 4)) applied to its pivot
    (``rig.heads``) when both are given, else the mean of the root joint's bone particles in ``x``
    (particle positions [m], shape (P, 3)), else the mean of all the rig's driven particles.
    """
    root = int(np.flatnonzero(rig.parents < 0)[0])
    if transforms is not None and rig.heads is not None:
        S = transforms[root]
        return S[:3, :3].astype(np.float64) @ rig.heads[root] + S[:3, 3]
    rows = rig.bone_particles[rig.bone_joints == root]
    rows = rows if len(rows) else np.arange(len(rig.driven_particles))
    return x[rig.driven_particles[rows]].astype(np.float64).mean(0)


def kabsch_numpy(canonical: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference Kabsch: the proper rotation R (3, 3) and translation t (3,) minimising
    ``sum |R a + t - b|^2`` for canonical ``a`` (n, 3) and current ``b`` (n, 3), in float64."""
    a = np.asarray(canonical, np.float64)
    b = np.asarray(current, np.float64)
    ca, cb = a.mean(0), b.mean(0)
    H = (a - ca).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca
