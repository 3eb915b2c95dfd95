"""Planted feet: stance phases of the motion and how far the simulated feet slip during them.

A foot is in *stance* while its target ankle is low and still: height within ``height_margin_m`` of
its lowest point in the clip and horizontal speed below ``speed_mps``, for at least ``min_frames``
frames. During a stance phase ``[s, e]`` the slip at frame ``t`` is the horizontal (x, z) drift of the
simulated ankle since ``s`` less the target ankle's own drift since ``s`` (so skating in the mocap
itself is not counted against the simulation); a phase's slip is the largest over its frames [m].
The ankle is found by name (``foot_joints``); its position is its recovered transform applied to its
canonical head.
"""

from __future__ import annotations

import numpy as np

__all__ = ["foot_joints", "stance_phases", "phase_slips"]


def foot_joints(joint_names) -> dict[str, int]:
    """``{"left": j, "right": j}``: per side the first joint whose name is an ankle (the ``foot`` role of
    ``gaussians.motion.joint_matching``: CMU ``LeftFoot``, SMPL ``left_ankle``, Mixamo, ...); a side
    without one is missing."""
    from gaussians.motion.joint_matching import parse_joint_name

    out = {}
    for j, name in enumerate(joint_names):
        side, roles = parse_joint_name(name)
        key = {"L": "left", "R": "right"}.get(side)
        if key and roles and roles[0] == "foot" and key not in out:
            out[key] = j
    return out


def stance_phases(ankle_m: np.ndarray, frame_dt: float, height_margin_m: float = 0.04, speed_mps: float = 0.15,
                  min_frames: int = 4) -> list[tuple[int, int]]:
    """``[(start, end)]`` (inclusive frames) where the target ankle trajectory ``ankle_m`` (T, 3) [m]
    (y up) is in stance (module docstring)."""
    a = np.asarray(ankle_m, np.float64)
    if len(a) < 2:
        return []
    low = a[:, 1] <= a[:, 1].min() + height_margin_m
    step = np.linalg.norm(np.diff(a[:, [0, 2]], axis=0), axis=1) / frame_dt
    speed = np.concatenate([step[:1], np.maximum(step[:-1], step[1:]), step[-1:]]) if len(step) > 1 else np.r_[step, step]
    stance = low & (speed < speed_mps)
    phases, start = [], None
    for t, s in enumerate(np.append(stance, False)):
        if s and start is None:
            start = t
        elif not s and start is not None:
            if t - start >= min_frames:
                phases.append((start, t - 1))
            start = None
    return phases


def phase_slips(sim_ankle_m: np.ndarray, target_ankle_m: np.ndarray, phases) -> list[float]:
    """The slip [m] of each stance phase (module docstring); ``sim_ankle_m`` / ``target_ankle_m`` (T, 3)."""
    sim = np.asarray(sim_ankle_m, np.float64)[:, [0, 2]]
    tgt = np.asarray(target_ankle_m, np.float64)[:, [0, 2]]
    out = []
    for s, e in phases:
        e = min(e, len(sim) - 1)
        if e <= s:
            continue
        drift = (sim[s:e + 1] - sim[s]) - (tgt[s:e + 1] - tgt[s])
        out.append(float(np.linalg.norm(drift, axis=1).max()))
    return out
