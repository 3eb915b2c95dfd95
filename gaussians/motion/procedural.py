"""Procedural motions for CMU-named rigs: idle, kick, punch, push, high five, jump, walk in place.

All rotations follow ``gaussians.motion.base``'s convention (about the rest joint heads, world axes; y
up, facing +z, left = +x). Leg rotations about x keep x fixed, so the kicking leg (and both legs
of the jump) are solved exactly in the sagittal (y, z) plane by two-link inverse kinematics; the
arms of the punch, the push and the high five by a 3D two-link IK with the elbow as a hinge (``_Arm``).
"""

from __future__ import annotations

import inspect
import logging
from typing import Callable

import numpy as np

from gaussians.core.geometry import quat_from_matrix
from gaussians.core.types import Rig
from gaussians.motion.base import KeyframedMotion, forward_kinematics, joint_rotations

__all__ = ["PROCEDURAL_MOTIONS", "procedural_motion"]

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


# ----------------------------------------------------------------------------------------------
# Shared helpers of the punch, push and jump
# ----------------------------------------------------------------------------------------------
def _smooth5(u):
    """Quintic smoothstep of ``u`` in [0, 1] (zero velocity and acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Right-handed orthonormal frame, shape (3, 3): columns a, b made orthogonal to a, a x b."""
    e1 = _unit(np.asarray(a, np.float64))
    e2 = _unit(b - (b @ e1) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


def _axis_deg(r: np.ndarray) -> tuple[tuple[float, float, float], float]:
    """``(axis, angle_deg)`` of a rotation matrix (3, 3), as a keyframe joint value."""
    q = quat_from_matrix(r)
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return X, 0.0
    return tuple(float(c) for c in q[1:] / s), float(np.degrees(2.0 * np.arctan2(s, q[0])))


def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) by ``angle_rad`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)


def _posed(rig: Rig, spec: dict) -> np.ndarray:
    """Skinning transforms (J, 4, 4), float64, of one pose spec (no root offset)."""
    return forward_kinematics(rig, joint_rotations(rig, spec)).astype(np.float64)


class _Arm:
    """Upper arm + forearm (+ hand) of one side, solved by two-link IK with a hinge elbow.

    The upper arm and forearm world rotations map the rest bone directions onto the posed ones and
    the rest arm-plane normal ``n0 = u0 x f0`` onto the posed one, so the elbow's own rotation is
    always a pure rotation about ``n0`` (a hinge); ``pole`` says where the elbow points.
    """

    def __init__(self, rig: Rig, side: str):
        self.side, self.sgn = side, (1.0 if side == "Left" else -1.0)
        self.names = (f"{side}Arm", f"{side}ForeArm", f"{side}Hand")
        self.i_arm, self.i_fore, self.i_hand = (rig.index(n) for n in self.names)
        self.i_parent = int(rig.parents[self.i_arm])
        h = rig.heads.astype(np.float64)
        self.shoulder, self.elbow, self.wrist = h[self.i_arm], h[self.i_fore], h[self.i_hand]
        self.u0, self.f0 = self.elbow - self.shoulder, self.wrist - self.elbow
        self.l1, self.l2 = float(np.linalg.norm(self.u0)), float(np.linalg.norm(self.f0))
        self.n0 = _unit(np.cross(self.u0, self.f0))
        fingers, thumb = f"{side}FingerBase", f"{side[0]}Thumb"
        self.has_fingers = fingers in rig.joint_names and f"{side}HandFinger1" in rig.joint_names
        self.hand0 = None  # rest hand frame: fingers, thumb side, fingers x thumb (+-palm normal)
        if self.has_fingers and thumb in rig.joint_names:
            f_dir = h[rig.index(fingers)] - self.wrist
            t_dir = rig.tails[rig.index(thumb)].astype(np.float64) - self.wrist
            self.hand0 = _frame(f_dir, t_dir)

    def shoulder_at(self, s: np.ndarray) -> np.ndarray:
        """Posed shoulder (``*Arm`` head) [m], shape (3,), under skinning transforms ``s`` (J, 4, 4)."""
        p = s[self.i_parent]
        return p[:3, :3] @ self.shoulder + p[:3, 3]

    def fist_spec(self, curl: float) -> dict:
        """Finger curl towards the palm by ``curl`` (0: rest, 1: fist); empty without finger joints."""
        if not self.has_fingers or self.hand0 is None:
            return {}
        f0, palm = self.hand0[:, 0], self.sgn * self.hand0[:, 2]
        k = tuple(float(c) for c in _unit(np.cross(f0, palm)))
        return {f"{self.side}FingerBase": (k, 70.0 * curl), f"{self.side}HandFinger1": (k, 90.0 * curl)}

    def solve(self, s: np.ndarray, wrist: np.ndarray, pole: np.ndarray, fingers_dir: np.ndarray | None = None) -> dict:
        """Arm, forearm (and hand) rotations putting the wrist (``*Hand`` head) at ``wrist`` [m].

        Args:
            s: Skinning transforms (J, 4, 4) of the pose so far (torso, shoulder girdle).
            wrist: Wrist target [m], shape (3,), within the arm's reach of the posed shoulder.
            pole: Direction the elbow points to, shape (3,).
            fingers_dir: If given, the hand is turned so its fingers point along it with the thumb
                to the body's midline (palm facing ``fingers x medial``, forward for an upward
                ``fingers_dir``); otherwise the hand follows the forearm.
        """
        rp = s[self.i_parent][:3, :3]
        sh = self.shoulder_at(s)
        d_vec = np.asarray(wrist, np.float64) - sh
        d = float(np.linalg.norm(d_vec))
        assert abs(self.l1 - self.l2) + 1e-3 < d < self.l1 + self.l2, f"wrist target out of reach: {d:.3f} m"
        e = d_vec / d
        perp = _unit(pole - (pole @ e) * e)
        cos_a = (self.l1**2 + d**2 - self.l2**2) / (2 * self.l1 * d)
        elbow = sh + self.l1 * (cos_a * e + np.sqrt(max(0.0, 1 - cos_a**2)) * perp)
        u, f = elbow - sh, wrist - elbow
        n = _unit(np.cross(u, f))
        w_arm = _frame(u, n) @ _frame(self.u0, self.n0).T
        w_fore = _frame(f, n) @ _frame(self.f0, self.n0).T
        w_hand = None
        if fingers_dir is not None and self.hand0 is not None:
            w_hand = _frame(np.asarray(fingers_dir, np.float64), np.array([-self.sgn, 0.0, 0.0])) @ self.hand0.T
            # Half the hand's twist about the forearm goes to the forearm (pronation), which keeps
            # the wrist where it is and halves the skin twist at the wrist.
            q = quat_from_matrix(w_fore.T @ w_hand)
            axis = _unit(self.f0)
            half = np.arctan2(q[1:] @ axis, q[0])  # half of the twist angle 2 atan2(q_axis, w)
            w_fore = w_fore @ _rotation(axis, half)
        spec = {self.names[0]: _axis_deg(rp.T @ w_arm), self.names[1]: _axis_deg(w_arm.T @ w_fore)}
        if w_hand is not None:
            spec[self.names[2]] = _axis_deg(w_fore.T @ w_hand)
        return spec


def _check_speed_duration(duration_s: float, speed: float, busy_s: float) -> None:
    """``speed`` in [0.25, 4]; the strike (``busy_s`` [s] at speed 1) fits between 0.35 and 0.8 of the duration."""
    if not (np.isfinite(speed) and 0.25 <= speed <= 4.0):
        raise ValueError(f"speed must be in [0.25, 4], got {speed}")
    d_min = busy_s / speed / 0.45
    if not (np.isfinite(duration_s) and duration_s >= d_min):
        raise ValueError(f"duration_s must be >= {d_min:.3f} s at speed {speed}, got {duration_s}")


# ----------------------------------------------------------------------------------------------
# Punch
# ----------------------------------------------------------------------------------------------
def _extend_hold_retract_keys(pose: Callable[[float], dict], t_ready: float, t_start: float, t_end: float,
                              t_hold: float, t_back: float, duration: float) -> list:
    """Keyframes of a strike: rest -> ``pose(0)`` by ``t_ready``, held to ``t_start``; extend along
    ``pose(w)`` (w eased 0 -> 1, ~120 keys/s) to ``t_end``; hold ``pose(1)`` to ``t_hold``; retract
    back to ``pose(0)`` by ``t_back``; rest at ``duration``."""
    keys = [(0.0, {}, None), (t_ready, pose(0.0), None), (t_start, pose(0.0), None)]
    for t0, t1, forward in ((t_start, t_end, True), (t_hold, t_back, False)):
        n = max(12, int(round((t1 - t0) * 120)))
        for u in np.linspace(0.0, 1.0, n + 1)[1:]:
            w = float(_smooth5(u)) if forward else 1.0 - float(_smooth5(u))
            keys.append((t0 + u * (t1 - t0), pose(w), None))
        if forward:
            keys.append((t_hold, pose(1.0), None))
    keys.append((duration, {}, None))
    return keys


def punch_motion(
    rig: Rig, side: str = "right", duration_s: float = 1.5, speed: float = 1.0, reach: float | None = None,
    lean_deg: float = 0.0,
) -> KeyframedMotion:
    """A straight punch: raise the fist to a chamber in front of the shoulder (fingers curled),
    extend it straight forward (+z) at shoulder height while the chest twists (12 deg), the
    shoulder girdle protracts (10 deg) and the torso leans forward by ``lean_deg`` (the body's
    weight behind the fist), hold, retract to the chamber, then return to rest. The fist is horizontal (knuckles forward, palm down) when
    the rig has the finger and thumb joints. The other arm counter-rotates against the twist, so
    its hand stays near its rest position; the legs stay at rest.

    The fist path is a straight line between the chamber and the strike point, timed by a quintic
    smoothstep (speed peaks half-way), solved by the hinge-elbow arm IK into dense keyframes
    (~120 per second). Timeline: chamber at 0.25 of the duration, strike starts at 0.35; extension
    0.15 s, hold 0.08 s, retraction 0.25 s (each divided by ``speed``); rest at the end.

    Args:
        rig: A CMU-named rig.
        side: Punching arm, ``"right"`` or ``"left"``.
        duration_s: Total duration [s], >= 1.067 / ``speed``.
        speed: Strike speed factor in [0.25, 4] (scales the extension / hold / retraction times).
        reach: How far forward [m] the wrist (``*Hand`` head) is at the strike than at rest, in
            [0.05, max], max being 97 % arm extension (0.359 m on the default Anny without a lean);
            None: the arm 95 % extended (0.349 m on Anny, elbow at ~144 deg). The lean adds its
            forward shift of the shoulder.
        lean_deg: Forward lean of the torso at the strike [deg], in [0, 20], at ``LowerBack``; it
            grows with the extension, so the chamber is where it is without it and the fist
            reaches deeper only while it strikes (~1 cm per degree on Anny).

    Returns:
        A Catmull-Rom ``KeyframedMotion`` with ``meta = {"kind": "punch", "side", "hand_joint",
        "strike_time_s", "strike_point", "reach_m"}`` (strike point: the wrist target [m], shape (3,)).
    """
    side_l = str(side).lower()
    if side_l not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    _check_speed_duration(duration_s, speed, 0.48)
    if not (np.isfinite(lean_deg) and 0.0 <= lean_deg <= 20.0):
        raise ValueError(f"lean_deg must be in [0, 20], got {lean_deg}")
    s, o = ("Left", "Right") if side_l == "left" else ("Right", "Left")
    need = [f"{s}Shoulder", f"{s}Arm", f"{s}ForeArm", f"{s}Hand", f"{o}Arm", "Spine", "Spine1"]
    _require_joints(rig, need + (["LowerBack"] if lean_deg > 0.0 else []), "punch")
    arm = _Arm(rig, s)
    i_other_parent = int(rig.parents[rig.index(f"{o}Arm")])
    sgn = arm.sgn
    D, v = float(duration_s), float(speed)

    def torso(w: float) -> dict:  # w: 0 chamber (slight wind-up), 1 strike; > 0 twists the punching shoulder forward
        tw, pr = -3.0 + 15.0 * w, 10.0 * w
        spec = {"Spine": (Y, -sgn * 0.4 * tw), "Spine1": (Y, -sgn * 0.6 * tw), f"{s}Shoulder": (Y, -sgn * pr)}
        if lean_deg > 0.0:
            spec["LowerBack"] = (X, lean_deg * max(w, 0.0))
        return spec

    # Strike point: shoulder height, a little inside the shoulder, ``reach`` ahead of the rest wrist.
    s_hit = _posed(rig, torso(1.0))
    sh_hit = arm.shoulder_at(s_hit)
    target_xy = np.array([0.7 * arm.shoulder[0], arm.shoulder[1]])
    lat = np.hypot(*(target_xy - sh_hit[:2]))

    def reach_at(extension: float) -> float:  # wrist travel with the arm ``extension`` x fully stretched
        return float(sh_hit[2] + np.sqrt((extension * (arm.l1 + arm.l2)) ** 2 - lat**2) - arm.wrist[2])

    reach_max = reach_at(0.97)
    if reach is None:
        reach = reach_at(0.95)
    if not (np.isfinite(reach) and 0.05 <= reach <= reach_max):
        raise ValueError(f"reach must be in [0.05, {reach_max:.3f}] m for this rig, got {reach}")
    target = np.array([target_xy[0], target_xy[1], arm.wrist[2] + reach])
    chamber = arm.shoulder_at(_posed(rig, torso(0.0))) + np.array([-sgn * 0.04, -0.10, 0.20])
    pole_c, pole_h = np.array([sgn * 0.3, -1.0, -0.3]), np.array([sgn * 0.4, -1.0, 0.0])
    fist = arm.fist_spec(1.0)

    def pose(w: float) -> dict:  # w in [0, 1]: chamber -> strike along the straight fist path
        spec = torso(w)
        sk = _posed(rig, spec)
        fingers = np.array([0.0, 0.6 * (1 - w), 1.0])  # knuckles lead; thumb to the midline: palm down
        spec.update(arm.solve(sk, (1 - w) * chamber + w * target, (1 - w) * pole_c + w * pole_h, fingers))
        spec[f"{o}Arm"] = _axis_deg(sk[i_other_parent][:3, :3].T)  # the other arm keeps its world orientation
        spec.update(fist)
        return spec

    t_c, t_s = 0.25 * D, 0.35 * D
    t_hit = t_s + 0.15 / v
    t_hold = t_hit + 0.08 / v
    t_back = t_hold + 0.25 / v
    keys = _extend_hold_retract_keys(pose, t_c, t_s, t_hit, t_hold, t_back, D)
    logger.info("punch (%s): strike at t = %.3f s, wrist %.3f m forward of rest", side_l, t_hit, reach)
    return KeyframedMotion(
        rig, keys, interpolation="catmull_rom",
        meta={"kind": "punch", "side": side_l, "hand_joint": f"{s}Hand", "strike_time_s": t_hit,
              "strike_point": target.astype(np.float32), "reach_m": float(reach)},
    )


# ----------------------------------------------------------------------------------------------
# Push
# ----------------------------------------------------------------------------------------------
def push_motion(rig: Rig, duration_s: float = 2.4, speed: float = 1.0, lean_deg: float = 10.0) -> KeyframedMotion:
    """A two-handed push: raise both hands in front of the chest with the palms facing forward
    (fingers up), push them straight forward to 95 % arm extension just below shoulder height
    while the torso leans forward by ``lean_deg``, hold, pull back to the chest, return to rest.
    The legs stay at rest.

    Both wrists follow straight lines timed by a quintic smoothstep, solved by the hinge-elbow arm
    IK into dense keyframes (~120 per second); the hands are turned so the fingers point up
    (70 deg above forward at full extension) with the thumbs to the midline, so the palms face +z.
    Timeline: hands ready at 0.25 of the duration, push starts at 0.35; extension 0.35 s, hold
    0.12 s, pull-back 0.35 s (each divided by ``speed``); rest at the end.

    Args:
        rig: A CMU-named rig (with ``*FingerBase``, ``*HandFinger1`` and ``LThumb`` / ``RThumb``).
        duration_s: Total duration [s], >= 1.822 / ``speed``.
        speed: Speed factor in [0.25, 4] (scales the extension / hold / pull-back times).
        lean_deg: Forward lean of the torso at full extension [deg], in [0, 30] (half at
            ``LowerBack``, half at ``Spine``).

    Returns:
        A Catmull-Rom ``KeyframedMotion`` with ``meta = {"kind": "push", "hand_joints",
        "extend_time_s"}``.
    """
    _check_speed_duration(duration_s, speed, 0.82)
    if not (np.isfinite(lean_deg) and 0.0 <= lean_deg <= 30.0):
        raise ValueError(f"lean_deg must be in [0, 30], got {lean_deg}")
    need = ["LowerBack", "Spine", "LThumb", "RThumb"]
    for sd in ("Left", "Right"):
        need += [f"{sd}Arm", f"{sd}ForeArm", f"{sd}Hand", f"{sd}FingerBase", f"{sd}HandFinger1"]
    _require_joints(rig, need, "push")
    arms = [_Arm(rig, "Left"), _Arm(rig, "Right")]
    D, v = float(duration_s), float(speed)

    def pose(w: float) -> dict:  # w in [0, 1]: hands at the chest -> pushed out
        lean = lean_deg * w
        spec = {"LowerBack": (X, 0.5 * lean), "Spine": (X, 0.5 * lean)}
        sk = _posed(rig, spec)
        for a in arms:
            sh = a.shoulder_at(sk)
            ready = sh + np.array([-a.sgn * 0.05, -0.14, 0.16])
            out = sh + 0.95 * (a.l1 + a.l2) * _unit(np.array([-a.sgn * 0.08, -0.12, 1.0]))
            elev = np.radians(80.0 - 10.0 * w)  # fingers' elevation above forward
            fingers = np.array([0.0, np.sin(elev), np.cos(elev)])
            spec.update(a.solve(sk, (1 - w) * ready + w * out, np.array([a.sgn * 0.5, -1.0, -0.2]), fingers))
        return spec

    t_r, t_p = 0.25 * D, 0.35 * D
    t_ext = t_p + 0.35 / v
    t_hold = t_ext + 0.12 / v
    t_back = t_hold + 0.35 / v
    keys = _extend_hold_retract_keys(pose, t_r, t_p, t_ext, t_hold, t_back, D)
    return KeyframedMotion(
        rig, keys, interpolation="catmull_rom",
        meta={"kind": "push", "hand_joints": ["LeftHand", "RightHand"], "extend_time_s": t_ext},
    )


# ----------------------------------------------------------------------------------------------
# High five
# ----------------------------------------------------------------------------------------------
def high_five_motion(rig: Rig, side: str = "right", duration_s: float = 2.0, speed: float = 1.0,
                     reach: float = 0.92) -> KeyframedMotion:
    """A high five: raise one open hand beside the head (palm forward, fingers up), swing it forward
    and up to meet a partner's hand above the shoulder, hold, pull back, return to rest. The other
    arm and the legs stay at rest. Two avatars facing each other, one with ``side="right"`` and the
    other with ``side="left"``, make mirrored motions whose palms meet (``configs/high_five.yaml``).

    The wrist (``*Hand`` head) follows a straight line from the raised pose to the meeting point,
    ``reach`` x the arm's length from the posed shoulder, 0.22 m above it and a little inside it,
    timed by a quintic smoothstep and solved by the hinge-elbow arm IK into dense keyframes (~120
    per second); the hand is turned so the fingers point up (60 deg above forward at the meeting
    point) with the thumb to the midline, so the palm faces +z. Timeline: hand raised at 0.25 of
    the duration, swing starts at 0.35; swing 0.30 s, hold 0.10 s, pull-back 0.30 s (each divided
    by ``speed``); rest at the end.

    Args:
        rig: A CMU-named rig (with ``*FingerBase``, ``*HandFinger1`` and ``LThumb`` / ``RThumb``).
        side: The arm, ``"right"`` or ``"left"``.
        duration_s: Total duration [s], >= 1.556 / ``speed``.
        speed: Speed factor in [0.25, 4] (scales the swing / hold / pull-back times).
        reach: Shoulder-to-wrist distance at the meeting point, as a fraction of the arm's length
            (upper arm + forearm), in [0.6, 0.97].

    Returns:
        A Catmull-Rom ``KeyframedMotion`` with ``meta = {"kind": "high_five", "side", "hand_joint",
        "contact_time_s", "meet_point"}`` (meet point: the wrist target [m], shape (3,)).
    """
    side_l = str(side).lower()
    if side_l not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    _check_speed_duration(duration_s, speed, 0.70)
    if not (np.isfinite(reach) and 0.6 <= reach <= 0.97):
        raise ValueError(f"reach must be in [0.6, 0.97], got {reach}")
    s = "Left" if side_l == "left" else "Right"
    _require_joints(rig, [f"{s}Arm", f"{s}ForeArm", f"{s}Hand", f"{s}FingerBase", f"{s}HandFinger1", f"{s[0]}Thumb"],
                    "high_five")
    arm = _Arm(rig, s)
    sk = _posed(rig, {})
    sh = arm.shoulder_at(sk)
    up, inward = 0.22, -arm.sgn * 0.04
    fwd = np.sqrt(max((reach * (arm.l1 + arm.l2)) ** 2 - up**2 - inward**2, 1e-6))
    meet = sh + np.array([inward, up, fwd])
    raised = sh + np.array([arm.sgn * 0.16, 0.20, 0.02])
    pole_r, pole_m = np.array([arm.sgn * 1.0, -1.0, -0.3]), np.array([arm.sgn * 0.6, -1.0, 0.0])
    D, v = float(duration_s), float(speed)

    def pose(w: float) -> dict:  # w in [0, 1]: hand raised -> at the meeting point
        elev = np.radians(80.0 - 20.0 * w)  # fingers' elevation above forward
        fingers = np.array([0.0, np.sin(elev), np.cos(elev)])
        return arm.solve(sk, (1 - w) * raised + w * meet, (1 - w) * pole_r + w * pole_m, fingers)

    t_r, t_s = 0.25 * D, 0.35 * D
    t_meet = t_s + 0.30 / v
    t_hold = t_meet + 0.10 / v
    t_back = t_hold + 0.30 / v
    keys = _extend_hold_retract_keys(pose, t_r, t_s, t_meet, t_hold, t_back, D)
    logger.info("high five (%s): hands meet at t = %.3f s, wrist at %s m", side_l, t_meet, np.round(meet, 3))
    return KeyframedMotion(
        rig, keys, interpolation="catmull_rom",
        meta={"kind": "high_five", "side": side_l, "hand_joint": f"{s}Hand", "contact_time_s": t_meet,
              "meet_point": meet.astype(np.float32)},
    )


# ----------------------------------------------------------------------------------------------
# Jump
# ----------------------------------------------------------------------------------------------
GRAVITY_M_S2 = 9.81


def jump_motion(rig: Rig, duration_s: float = 2.0, height: float = 0.30, crouch_depth: float = 0.15) -> KeyframedMotion:
    """A standing vertical jump: crouch (root lowered by ``crouch_depth``, pelvis tipped forward,
    knees and hips bent, arms back), push off with constant acceleration (heels rising, toes
    planted, arms swinging forward-up), fly ballistically so the root rises ``height`` above its
    take-off height, land toes first and absorb into a crouch of 0.7 ``crouch_depth`` with
    constant deceleration, then stand up to rest.

    Root height y(t) [m] relative to rest: lowering by a quintic smoothstep; push
    ``-c + a t^2 / 2`` up to the take-off height ``delta`` (heels up, legs straight) at speed
    ``v0 = sqrt(2 g height)``; flight ``delta + v0 t - g t^2 / 2`` for ``2 v0 / g`` s with
    ``g = 9.81 m/s^2``; landing ``delta - v0 t + a' t^2 / 2`` to rest at ``-0.7 c``; a smoothstep
    back to 0. On the ground the toes stay on their rest spot (sagittal two-link IK with the root
    offset and pelvis pitch) and the toes stay flat; in flight the legs keep the take-off shape
    relative to the hips, knees tucking by up to ``min(0.4 height, 0.15)`` m at the apex, so the
    feet rise about ``height`` off the ground. Dense keyframes (~120 per second, Catmull-Rom; the
    ballistic root is reproduced exactly inside the flight).

    Args:
        rig: A CMU-named rig.
        duration_s: Total duration [s]; the push, flight and landing take what physics gives, the
            rest (>= 0.8 s) goes to crouching, standing up and a final hold.
        height: Rise of the root during the flight [m], in [0.02, 0.8].
        crouch_depth: How far the root drops in the preparatory crouch [m], in [0.03, 0.3].

    Returns:
        A Catmull-Rom ``KeyframedMotion`` with ``meta = {"kind": "jump", "height_m",
        "takeoff_time_s", "apex_time_s", "landing_time_s", "takeoff_speed_m_s",
        "takeoff_root_height_m"}`` (root offsets [m] relative to rest).
    """
    if not (np.isfinite(height) and 0.02 <= height <= 0.8):
        raise ValueError(f"height must be in [0.02, 0.8] m, got {height}")
    if not (np.isfinite(crouch_depth) and 0.03 <= crouch_depth <= 0.3):
        raise ValueError(f"crouch_depth must be in [0.03, 0.3] m, got {crouch_depth}")
    sides = ("Left", "Right")
    _require_joints(rig, [f"{sd}{n}" for sd in sides for n in ("UpLeg", "Leg", "Foot", "ToeBase", "Arm", "ForeArm")]
                    + ["LowerBack"], "jump")
    legs = {sd: _SagittalLeg(rig, sd) for sd in sides}
    root = int(np.flatnonzero(rig.parents < 0)[0])
    root_yz = rig.heads[root, 1:].astype(np.float64)
    g, c, h = GRAVITY_M_S2, float(crouch_depth), float(height)
    c_land = 0.7 * c

    # Heels up, legs as straight as at rest: root height delta(pitch) on the toes, per extra pitch.
    leg = legs["Left"]
    d_rest = float(np.linalg.norm(leg.ankle - leg.hip))
    extra = np.linspace(0.0, 40.0, 81)
    pp = np.radians(leg.pitch0 + extra)
    ay, az = leg.toe[0] + leg.l3 * np.sin(pp), leg.toe[1] - leg.l3 * np.cos(pp)
    lift = ay + np.sqrt(d_rest**2 - (leg.hip[1] - az) ** 2) - leg.hip[0]
    lift -= lift[0]  # exactly 0 at the rest pitch
    delta = float(lift[-1])
    assert np.all(np.diff(lift) > 0), "root height on the toes must grow with the pitch"

    v0 = float(np.sqrt(2 * g * h))
    t_flight = 2 * v0 / g
    t_push = 2 * (c + delta) / v0
    t_land = 2 * (delta + c_land) / v0
    free = float(duration_s) - (t_push + t_flight + t_land) if np.isfinite(duration_s) else -1.0
    if free < 0.8:
        d_min = t_push + t_flight + t_land + 0.8
        raise ValueError(f"duration_s must be >= {d_min:.3f} s for height {h} m and crouch_depth {c} m, got {duration_s}")
    t1 = 0.35 * free  # crouch bottom
    t2 = t1 + 0.05 * free  # push starts
    t3 = t2 + t_push  # take-off
    t4 = t3 + t_flight  # touch-down
    t5 = t4 + t_land  # landing bottom
    t6 = t5 + 0.4 * free  # standing again
    D = float(duration_s)
    a_push, a_land = v0**2 / (2 * (c + delta)), v0**2 / (2 * (delta + c_land))
    tuck = min(0.4 * h, 0.15)

    def root_y(t: float) -> float:
        if t <= t1:
            return -c * float(_smooth5(t / t1))
        if t <= t2:
            return -c
        if t <= t3:
            return -c + 0.5 * a_push * (t - t2) ** 2
        if t <= t4:
            return delta + v0 * (t - t3) - 0.5 * g * (t - t3) ** 2
        if t <= t5:
            return delta - v0 * (t - t4) + 0.5 * a_land * (t - t4) ** 2
        if t <= t6:
            return -c_land * (1.0 - float(_smooth5((t - t5) / (t6 - t5))))
        return 0.0

    # Arms (about x at the shoulder; > 0 back) and elbows at the phase instants, smoothstepped.
    arm_keys = np.array([[0.0, 0.0, 0.0], [t1, 40.0, 10.0], [t2, 40.0, 10.0], [t3, -80.0, 20.0],
                         [t3 + 0.5 * t_flight, -110.0, 25.0], [t4, -60.0, 20.0], [t5, -30.0, 15.0], [t6, 0.0, 0.0]])

    def arm_angles(t: float) -> tuple[float, float]:
        i = int(np.clip(np.searchsorted(arm_keys[:, 0], t, side="right") - 1, 0, len(arm_keys) - 2))
        (ta, sa, ea), (tb, sb, eb) = arm_keys[i], arm_keys[i + 1]
        u = float(_smooth5((t - ta) / (tb - ta))) if t < t6 else 1.0
        return sa + u * (sb - sa), ea + u * (eb - ea)

    def pose(t: float) -> tuple[dict, np.ndarray]:
        y = root_y(t)
        in_flight = t3 < t < t4
        phi = 110.0 * max(0.0, -y)  # pelvis pitch [deg], forward with the crouch depth
        cp, sp = np.cos(np.radians(phi)), np.sin(np.radians(phi))
        spec: dict = {}
        if phi > 0:
            spec[rig.joint_names[root]] = (X, phi)
            spec["LowerBack"] = (X, -0.4 * phi)
        if in_flight:
            tau = (t - t3) / t_flight
            pitch, toe_flat = leg.pitch0 + 40.0, -40.0 * np.cos(np.pi * tau) ** 2
            rise = y - delta + tuck * np.sin(np.pi * tau) ** 2  # toes follow the hips, tucking up
        else:
            pitch = leg.pitch0 + float(np.interp(y, lift, extra)) if y > 0 else leg.pitch0
            toe_flat, rise = -(pitch - leg.pitch0), 0.0
        for sd, lg in legs.items():
            rel = lg.hip - root_yz  # the hip about the root head, pitched, then offset
            hip = root_yz + np.array([rel[0] * cp - rel[1] * sp, rel[0] * sp + rel[1] * cp]) + np.array([y, 0.0])
            ty, tz = lg.toe[0] + rise - (hip[0] - lg.hip[0]), lg.toe[1] - (hip[1] - lg.hip[1])
            th_h, th_k, th_f = lg.solve(np.float64(ty), np.float64(tz), np.float64(pitch))
            spec.update({f"{sd}UpLeg": (X, float(th_h) - phi), f"{sd}Leg": (X, float(th_k)),
                         f"{sd}Foot": (X, float(th_f)), f"{sd}ToeBase": (X, float(toe_flat))})
        sa, ea = arm_angles(t)
        for sd in sides:
            spec[f"{sd}Arm"] = (X, sa)
            spec[f"{sd}ForeArm"] = (X, -ea)
        return spec, np.array([0.0, y, 0.0])

    bounds = [0.0, t1, t2, t3, t4, t5, t6] + ([D] if D > t6 + 1e-6 else [])
    times = [0.0]
    for ta, tb in zip(bounds[:-1], bounds[1:]):
        n = max(2, int(np.ceil((tb - ta) * 120)))
        times += list(np.linspace(ta, tb, n + 1)[1:])
    keys = [(float(t), *pose(float(t))) for t in times]
    keys[-1] = (D, {}, None)
    logger.info("jump: take-off %.3f s at %.2f m/s, flight %.3f s, landing %.3f s", t3, v0, t_flight, t4)
    return KeyframedMotion(
        rig, keys, interpolation="catmull_rom",
        meta={"kind": "jump", "height_m": h, "takeoff_time_s": t3, "apex_time_s": t3 + 0.5 * t_flight,
              "landing_time_s": t4, "takeoff_speed_m_s": v0, "takeoff_root_height_m": delta},
    )


PROCEDURAL_MOTIONS: dict[str, Callable[..., KeyframedMotion]] = {
    "idle": idle_motion,
    "kick": kick_motion,
    "punch": punch_motion,
    "push": push_motion,
    "high_five": high_five_motion,
    "jump": jump_motion,
    "walk_in_place": walk_in_place_motion,
}


def procedural_motion(name: str, rig: Rig, **params) -> KeyframedMotion:
    """A procedural motion by name (defined below):

    * ``"idle"`` (``duration_s``): hold the rest pose.
    * ``"kick"`` (``side``, ``duration_s``, ``height``, ``reach``): a standing kick, >= 2 s by default.
    * ``"punch"`` (``side``, ``duration_s``, ``speed``, ``reach``, ``lean_deg``): a straight punch, the
      fist extended ``reach`` [m] forward (+z) at shoulder height with a torso twist (and a forward
      lean), then retracted.
    * ``"push"`` (``duration_s``, ``speed``, ``lean_deg``): a two-handed push, palms out, torso
      leaning forward.
    * ``"high_five"`` (``side``, ``duration_s``, ``speed``, ``reach``): one open hand raised and swung
      forward to meet a partner's above the shoulder, palm forward; mirror it with the other side.
    * ``"jump"`` (``duration_s``, ``height``, ``crouch_depth``): crouch, take-off, ballistic flight
      (root rising ``height`` [m] under g = 9.81 m/s^2, feet off the ground), landing crouch.
    * ``"walk_in_place"`` (``duration_s``, ``period_s``, ``lift_deg``, ``arm_swing_deg``): marching.

    Raises:
        ValueError: for an unknown name or parameter (the message lists the allowed ones).
    """
    if name not in PROCEDURAL_MOTIONS:
        raise ValueError(f"motion name must be one of {sorted(PROCEDURAL_MOTIONS)}, got {name!r}")
    fn = PROCEDURAL_MOTIONS[name]
    allowed = [p for p in inspect.signature(fn).parameters if p != "rig"]
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"motion {name!r} parameters must be among {allowed}, got unknown {unknown}")
    return fn(rig, **params)
