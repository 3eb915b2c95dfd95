"""Do two avatars' hands pass through each other? The gap between their hands' material, per frame.

A hand is every particle of the avatar (surface Gaussians, interior filling, bone particles) whose
most-weighted joint is a hand joint (``hand_joints``: the wrist, finger and thumb joints, found by
name). Each particle stands for its rest volume ``V_p``, a ball of radius ``r_p = (3 V_p / 4 pi)^(1/3)``.
The gap between hands ``A`` and ``B`` is

    gap = min over p in A, q in B of  |x_p - x_q| - (r_p + r_q)   [m]

>= 0 while no particle of one hand overlaps a particle of the other, i.e. while the two hands'
material does not interpenetrate; < 0 once it does. It needs no surface normals (a reduced-size
hand has only a few dozen surface Gaussians, fewer than a surface-based inside test needs), and a
hand pushed into the other one cannot hide: its particles would come closer than their radii to
the other's (the fill is no coarser than ``dx / 2``). ``hand_gap_target_m`` is the same for the
commanded pose (LBS of the canonical positions under the target transforms); ``hand_distance_m`` is
the plain minimum distance between the two hands' particle centres.

The gap alone cannot tell hands that stayed apart from hands that went right through each other
between two frames (or whose commanded paths cross, as a high five's do): ``hand_separation_m``
is, over every pair of hands (one per avatar), the least distance by which the first avatar's hand
centroid stays on its own side of the other's, measured along the horizontal line from the first
avatar to the second (their particle centroids at the start): > 0 while no hand has crossed over,
< 0 once one has. ``hand_separation_target_m`` is the same for the commanded pose.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HandGaps", "hand_joints"]

_HAND_ROLES = ("hand", "finger_base", "finger", "thumb")


def hand_joints(joint_names) -> dict[str, list[int]]:
    """``{"left": [j, ...], "right": [j, ...]}``: per side the joints of the hand (``parse_joint_name``
    roles ``hand``, ``finger_base``, ``finger``, ``thumb``: CMU ``LeftHand``, ``LThumb``,
    ``LeftHandFinger1``, SMPL ``left_wrist``, Mixamo ``LeftHandIndex2``, ...); a side without one is missing."""
    from gaussians.motion.joint_matching import parse_joint_name

    out: dict[str, list[int]] = {}
    for j, name in enumerate(joint_names):
        side, roles = parse_joint_name(name)
        key = {"L": "left", "R": "right"}.get(side)
        if key and roles and roles[0] in _HAND_ROLES:
            out.setdefault(key, []).append(j)
    return out


def _gap(p: np.ndarray, rp: np.ndarray, q: np.ndarray, rq: np.ndarray) -> tuple[float, float]:
    """(min of |p - q| - (r_p + r_q), min of |p - q|) over all pairs [m]; p (N, 3), q (M, 3); in row
    chunks, so a full-size hand (~10^3 particles) needs a few MB."""
    gap, dist = np.inf, np.inf
    for s in range(0, len(p), 512):
        d = np.sqrt(((p[s:s + 512, None, :] - q[None, :, :]) ** 2).sum(-1))
        gap = min(gap, float((d - rp[s:s + 512, None] - rq[None, :]).min()))
        dist = min(dist, float(d.min()))
    return gap, dist


class HandGaps:
    """Per avatar, the gap between its hands and the nearest other avatar's (module docstring).

    Args:
        scene: The prepared ``pipeline.scene.Scene``; avatars whose ``hand_joints`` are empty are left out.
    """

    def __init__(self, scene) -> None:
        self.scene = scene
        self.hands: list[dict | None] = []
        volumes = scene.particles.volumes
        for a in scene.avatars:
            rig = scene.rigs[a.rig]
            joints = sorted(j for js in (a.hand_joints or {}).values() for j in js)
            dominant = rig.skin_indices[np.arange(len(rig.driven_particles)), rig.skin_weights.argmax(1)]
            rows = np.flatnonzero(np.isin(dominant, joints))
            if len(rows) == 0:
                self.hands.append(None)
                continue
            particles = rig.driven_particles[rows]
            sides = [np.isin(dominant[rows], js) for js in a.hand_joints.values()]
            self.hands.append({"rows": rows, "particles": particles, "sides": [m for m in sides if m.any()],
                               "radius": np.cbrt(3.0 * volumes[particles].astype(np.float64) / (4.0 * np.pi)),
                               "centre": scene.particles.positions[rig.driven_particles].mean(0).astype(np.float64)})

    @property
    def active(self) -> bool:
        """Whether two or more avatars have hands to compare."""
        return sum(h is not None for h in self.hands) >= 2

    def _positions(self, i: int, x: np.ndarray | None, frame: int) -> np.ndarray:
        h = self.hands[i]
        if x is not None:
            return np.asarray(x[h["particles"]], np.float64)
        from gaussians.core.skinning import lbs_numpy

        rig = self.scene.rigs[self.scene.avatars[i].rig]
        rows = h["rows"]
        f = min(frame, len(rig.targets) - 1)
        return np.asarray(lbs_numpy(rig.canonical[rows], rig.skin_indices[rows], rig.skin_weights[rows], rig.targets[f]),
                          np.float64)

    def measure(self, x: np.ndarray | None, frame: int = 0) -> list[tuple[float, float, float] | None]:
        """Per avatar ``(gap [m], min distance [m], separation [m])`` between its hands and the other
        avatars' (the least over them; None for an avatar without hands), for simulated positions
        ``x`` (P, 3) [m], or for the commanded pose of ``frame`` when ``x`` is None."""
        pos = [self._positions(i, x, frame) if h is not None else None for i, h in enumerate(self.hands)]
        out: list[list[float] | None] = [None] * len(self.hands)
        for i in range(len(pos)):
            for k in range(i + 1, len(pos)):
                if pos[i] is None or pos[k] is None:
                    continue
                hi, hk = self.hands[i], self.hands[k]
                gap, dist = _gap(pos[i], hi["radius"], pos[k], hk["radius"])
                u = hk["centre"] - hi["centre"]
                u[1] = 0.0
                u /= max(float(np.linalg.norm(u)), 1e-12)
                sep = min(float((pos[k][mk].mean(0) - pos[i][mi].mean(0)) @ u) for mi in hi["sides"] for mk in hk["sides"])
                for a in (i, k):
                    if out[a] is None:
                        out[a] = [gap, dist, sep]
                    else:
                        out[a] = [min(out[a][0], gap), min(out[a][1], dist), min(out[a][2], sep)]
        return [tuple(o) if o is not None else None for o in out]
