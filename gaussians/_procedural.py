"""Procedural motions for CMU-named rigs: idle, kick, walk in place.

All rotations follow ``gaussians.motion``'s convention (about the rest joint heads, world axes; y
up, facing +z, left = +x). Leg rotations about x keep x fixed, so the kicking leg is solved
exactly in the sagittal (y, z) plane by two-link inverse kinematics.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from ._types import Rig
from .motion import KeyframedMotion

logger = logging.getLogger(__name__)

X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _require_joints(rig: Rig, names: list[str], motion: str) -> None:
    missing = [n for n in names if n not in rig.joint_names]
    if missing:
        raise ValueError(f"motion {motion!r} needs CMU-named joints {missing}, got a rig with {rig.joint_names}")


def idle_motion(rig: Rig, duration_s: float = 2.0) -> KeyframedMotion:
    """Hold the rest pose for ``duration_s`` [s]."""
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    return KeyframedMotion(rig, [(0.0, {}, None), (float(duration_s), {}, None)], meta={"kind": "idle"})


# ----------------------------------------------------------------------------------------------
# Kick
# ----------------------------------------------------------------------------------------------
class _SagittalLeg:
    """Two-link leg + foot in the (y, z) plane; angles in degrees, forward / toes-down positive."""

    def __init__(self, rig: Rig, side: str):
        h = rig.heads.astype(np.float64)
        self.hip, self.knee = h[rig.index(f"{side}UpLeg"), 1:], h[rig.index(f"{side}Leg"), 1:]
        self.ankle, self.toe = h[rig.index(f"{side}Foot"), 1:], h[rig.index(f"{side}ToeBase"), 1:]
        self.l1 = float(np.linalg.norm(self.knee - self.hip))
        self.l2 = float(np.linalg.norm(self.ankle - self.knee))
        self.l3 = float(np.linalg.norm(self.toe - self.ankle))
        # (y, z) -> forward angle from straight down; foot: toes-down angle from +z.
        self.thigh0 = np.degrees(np.arctan2(self.knee[1] - self.hip[1], self.hip[0] - self.knee[0]))
        self.shin0 = np.degrees(np.arctan2(self.ankle[1] - self.knee[1], self.knee[0] - self.ankle[0]))
        self.pitch0 = np.degrees(np.arctan2(self.ankle[0] - self.toe[0], self.toe[1] - self.ankle[1]))

    def solve(self, toe_y: np.ndarray, toe_z: np.ndarray, pitch_deg: np.ndarray):
        """Hip, knee, ankle rotations about +x [deg] putting the ball joint at (y, z) with the foot
        pitched ``pitch_deg`` toes-down (arrays of equal shape)."""
        p = np.radians(pitch_deg)
        ay, az = toe_y + self.l3 * np.sin(p), toe_z - self.l3 * np.cos(p)
        dy, dz = self.hip[0] - ay, az - self.hip[1]
        d = np.clip(np.hypot(dy, dz), abs(self.l1 - self.l2) + 1e-3, 0.999 * (self.l1 + self.l2))
        beta = np.arccos(np.clip((self.l1**2 + self.l2**2 - d**2) / (2 * self.l1 * self.l2), -1, 1))
        gamma = np.arccos(np.clip((self.l1**2 + d**2 - self.l2**2) / (2 * self.l1 * d), -1, 1))
        thigh = np.degrees(np.arctan2(dz, dy) + gamma)  # knee bends backward: knee ahead of the line
        knee_flex = 180.0 - np.degrees(beta)
        shin = thigh - knee_flex
        th_h = self.thigh0 - thigh
        th_k = (thigh - shin) - (self.thigh0 - self.shin0)
        th_f = pitch_deg - self.pitch0 - th_h - th_k
        return th_h, th_k, th_f


def _lerp_pose(a: dict, b: dict, u: float) -> dict:
    """Interpolate two poses with the same structure {joint: [(axis, deg), ...]}."""
    return {j: [(ax, (1 - u) * da + u * db) for (ax, da), (_, db) in zip(a[j], b[j])] for j in a}


def _upper_body(side: str) -> dict[str, dict]:
    """Arm / torso poses of the kick phases (``side`` = kicking side)."""
    other = "Left" if side == "Right" else "Right"
    sgn = 1.0 if side == "Left" else -1.0  # +z raises the left arm sideways, -z the right arm
    k, f = f"{side}Arm", f"{other}Arm"
    kf, ff = f"{side}ForeArm", f"{other}ForeArm"

    def pose(k_fwd, k_out, f_fwd, f_out, elbow, lean, twist):
        return {
            k: [(X, k_fwd), (Z, sgn * k_out)], f: [(X, f_fwd), (Z, -sgn * f_out)],
            kf: [(X, -elbow)], ff: [(X, -elbow)],
            "LowerBack": [(X, lean)], "Spine1": [(Y, sgn * twist)],
        }

    # Arm forward = negative angle about x; lean forward = positive; twist > 0 brings the kicking
    # side's shoulder forward (shoulders counter-rotate against the hips).
    return {
        "rest": pose(0, 0, 0, 0, 0, 0, 0),
        "ready": pose(-4, 3, 0, 8, 8, 3, 0),
        "windup": pose(-22, 5, 18, 15, 15, 6, -6),
        "contact": pose(15, 10, -20, 25, 15, -5, 6),
        "follow": pose(24, 12, -28, 22, 12, -10, 8),
        "recover": pose(6, 4, -6, 8, 8, -2, 0),
    }


def kick_motion(
    rig: Rig, side: str = "right", duration_s: float = 2.4, height: float = 0.10, reach: float = 0.20
) -> KeyframedMotion:
    """A standing kick: stand, shift, wind the kicking leg back (knee bent), swing it forward so the
    ball of the foot passes ``(height, reach)`` at full speed with the toes pointed (instep), follow
    through high, then return to rest. Arms counter-swing and the torso leans back at contact; the
    standing leg stays straight and planted.

    The swing is driven by a toe path around the hip (angle and distance), timed by a quintic
    smoothstep whose speed peaks at the contact instant (at half the duration), and solved by
    sagittal two-link IK into dense keyframes (~120 per second). Phases (fractions of the
    duration): ready 0.20, wind-up 0.42, contact 0.50, follow-through 0.58, recover 0.80, rest 1.

    Args:
        rig: A CMU-named rig.
        side: Kicking leg, ``"right"`` or ``"left"``.
        duration_s: Total duration [s], >= 1.
        height: Height [m] of the kicking ball-of-foot joint (``*ToeBase`` head) at contact, in
            [0.04, 0.4]; a ball of radius r is hit near its centre when ``height`` ~ r.
        reach: Its z [m] (forward of the pelvis) at contact, in [0.0, 0.45]; the default 0.20 is
            in front of the rest toes (~0.15), so a ball there does not touch the standing avatar.

    Returns:
        A Catmull-Rom ``KeyframedMotion`` with ``meta = {"kind": "kick", "side", "toe_joint",
        "contact_key_time_s"}``; ``kick_contact_point`` gives where the ball should sit.
    """
    side_l = str(side).lower()
    if side_l not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if not (np.isfinite(duration_s) and duration_s >= 1.0):
        raise ValueError(f"duration_s must be >= 1 s, got {duration_s}")
    if not (0.04 <= height <= 0.4):
        raise ValueError(f"height must be in [0.04, 0.4] m, got {height}")
    if not (0.0 <= reach <= 0.45):
        raise ValueError(f"reach must be in [0.0, 0.45] m, got {reach}")
    s = side_l.capitalize()
    _require_joints(rig, [f"{s}UpLeg", f"{s}Leg", f"{s}Foot", f"{s}ToeBase", "LeftArm", "RightArm",
                          "LeftForeArm", "RightForeArm", "LowerBack", "Spine1"], "kick")
    leg = _SagittalLeg(rig, s)
    upper = _upper_body(s)
    D = float(duration_s)
    t_ready, t_wind, t_contact, t_follow, t_recover = 0.20 * D, 0.42 * D, 0.50 * D, 0.58 * D, 0.80 * D

    # Toe path around the hip: angle psi from straight down (forward +), distance r; contact at s = 0.
    hy, hz = leg.hip
    psi_c = np.degrees(np.arctan2(reach - hz, hy - height))
    r_c = float(np.hypot(reach - hz, hy - height))
    r_max = 0.98 * (leg.l1 + leg.l2 + leg.l3)
    if r_c > r_max:
        raise ValueError(f"height and reach must be within the leg's reach {r_max:.3f} m from the hip, got {r_c:.3f} m")
    span = 62.0  # degrees behind / ahead of the contact angle at wind-up / follow-through
    r_w, r_f = 0.58 * (leg.l1 + leg.l2), min(r_max, 0.97 * (leg.l1 + leg.l2 + leg.l3))
    p_w, p_c, p_f = 100.0, 60.0, 40.0  # foot pitch (toes down) at wind-up, contact, follow-through

    def swing(sv: np.ndarray):
        psi = psi_c + span * sv
        r = r_c + 0.5 * sv * (r_f - r_w) + sv**2 * (0.5 * (r_f + r_w) - r_c)
        pitch = np.where(sv < 0, p_c + sv * (p_c - p_w), p_c + sv * (p_f - p_c))
        ty = hy - r * np.cos(np.radians(psi))
        tz = hz + r * np.sin(np.radians(psi))
        return leg.solve(ty, tz, pitch)

    names = (f"{s}UpLeg", f"{s}Leg", f"{s}Foot")

    def leg_spec(h, k, f):
        return {names[0]: [(X, float(h))], names[1]: [(X, float(k))], names[2]: [(X, float(f))]}

    keys = [(0.0, {}, None)]
    keys.append((t_ready, {**leg_spec(-4.0, 12.0, -8.0), **upper["ready"]}, None))
    n = max(16, int(round((t_follow - t_wind) * 120)))
    us = np.linspace(0.0, 1.0, n + 1)
    smooth = us**3 * (10 - 15 * us + 6 * us**2)  # quintic smoothstep: speed peaks at u = 0.5
    sv = 2 * smooth - 1
    th_h, th_k, th_f = swing(sv)
    for u, a, b, c, v in zip(us, th_h, th_k, th_f, sv):
        ub = _lerp_pose(upper["windup"], upper["contact"], v + 1) if v < 0 else _lerp_pose(upper["contact"], upper["follow"], v)
        keys.append((t_wind + u * (t_follow - t_wind), {**leg_spec(a, b, c), **ub}, None))
    keys.append((t_recover, {**leg_spec(-22.0, 42.0, -12.0), **upper["recover"]}, None))
    keys.append((0.9 * D, {**leg_spec(-6.0, 14.0, -8.0), **_lerp_pose(upper["recover"], upper["rest"], 0.7)}, None))
    keys.append((D, {}, None))
    logger.info("kick (%s): contact at t = %.2f s, ball joint at height %.3f m, z %.3f m", side_l, t_contact, height, reach)
    return KeyframedMotion(
        rig, keys, interpolation="catmull_rom",
        meta={"kind": "kick", "side": side_l, "toe_joint": f"{s}ToeBase", "contact_key_time_s": t_contact},
    )


# ----------------------------------------------------------------------------------------------
# Walk in place
# ----------------------------------------------------------------------------------------------
def walk_in_place_motion(
    rig: Rig, duration_s: float = 4.0, period_s: float = 1.0, lift_deg: float = 35.0, arm_swing_deg: float = 18.0
) -> KeyframedMotion:
    """Marching in place: legs lift alternately (hip flexion ``lift_deg``, knee bent twice that,
    foot kept level), arms swing opposite to the legs. ``period_s`` is one left + right cycle."""
    if not (np.isfinite(duration_s) and duration_s > 0 and np.isfinite(period_s) and period_s > 0):
        raise ValueError(f"duration_s and period_s must be > 0, got {duration_s} and {period_s}")
    if not (0.0 <= lift_deg <= 80.0):
        raise ValueError(f"lift_deg must be in [0, 80], got {lift_deg}")
    _require_joints(rig, ["LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "LeftArm", "RightArm"], "walk_in_place")

    def lift(side: str) -> dict:
        other = "Left" if side == "Right" else "Right"
        return {
            f"{side}UpLeg": (X, -lift_deg), f"{side}Leg": (X, 2.0 * lift_deg), f"{side}Foot": (X, -lift_deg),
            f"{side}Arm": (X, arm_swing_deg), f"{other}Arm": (X, -arm_swing_deg),
        }

    quarter = 0.25 * period_s
    keys, k = [(0.0, {}, None)], 1
    while k * quarter <= duration_s + 1e-9:
        phase = k % 4  # 1: left up, 2: neutral, 3: right up, 0: neutral
        keys.append((k * quarter, lift("Left") if phase == 1 else lift("Right") if phase == 3 else {}, None))
        k += 1
    if keys[-1][1]:  # end on a neutral pose
        keys.append((k * quarter, {}, None))
    return KeyframedMotion(rig, keys, interpolation="catmull_rom", meta={"kind": "walk_in_place"})


PROCEDURAL_MOTIONS: dict[str, Callable[..., KeyframedMotion]] = {
    "idle": idle_motion,
    "kick": kick_motion,
    "walk_in_place": walk_in_place_motion,
}
