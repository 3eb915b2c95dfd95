"""Procedural punch, push, high five and jump on the Anny rig: reach, symmetry, ballistics, rigidity, ground."""

from __future__ import annotations

import numpy as np
import pytest

from gaussians import Rig, procedural_motion
from gaussians.core.skinning import lbs_numpy, posed_heads

G = 9.81


@pytest.fixture(scope="module")
def rig(avatar) -> Rig:
    return avatar.rig


@pytest.fixture(scope="module")
def motions(rig) -> dict:
    return {
        "punch_right": procedural_motion("punch", rig),
        "punch_left": procedural_motion("punch", rig, side="left"),
        "push": procedural_motion("push", rig),
        "high_five_right": procedural_motion("high_five", rig),
        "high_five_left": procedural_motion("high_five", rig, side="left"),
        "jump": procedural_motion("jump", rig),
    }


def _heads(rig: Rig, motion, times) -> np.ndarray:
    """Posed joint heads [m], shape (T, J, 3)."""
    return posed_heads(rig.heads, motion.sample(np.asarray(times, np.float64)))


def _tiny_rig() -> Rig:
    heads = np.float32([[0, 1, 0], [0.2, 1, 0]])
    rest = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
    rest[:, :3, 3] = heads
    return Rig(["root", "a"], np.int32([-1, 0]), rest, np.float32([[0, 1.2, 0], [0.2, 0.6, 0]]))


# ----------------------------------------------------------------------------------------------
# Registry and parameter errors
# ----------------------------------------------------------------------------------------------
def test_registry_and_parameter_errors(rig):
    with pytest.raises(ValueError, match=r"motion name must be one of \['high_five', 'idle', 'jump', 'kick', 'punch', 'push', 'walk_in_place'\], got 'dance'"):
        procedural_motion("dance", rig)
    with pytest.raises(ValueError, match=r"motion 'punch' parameters must be among \['side', 'duration_s', 'speed', 'reach', 'lean_deg'\], got unknown \['height'\]"):
        procedural_motion("punch", rig, height=0.1)
    with pytest.raises(ValueError, match=r"motion 'push' parameters must be among \['duration_s', 'speed', 'lean_deg'\], got unknown \['side'\]"):
        procedural_motion("push", rig, side="left")
    with pytest.raises(ValueError, match=r"motion 'jump' parameters must be among \['duration_s', 'height', 'crouch_depth'\], got unknown \['speed'\]"):
        procedural_motion("jump", rig, speed=2.0)
    with pytest.raises(ValueError, match="side must be 'right' or 'left', got 'up'"):
        procedural_motion("punch", rig, side="up")
    with pytest.raises(ValueError, match=r"speed must be in \[0.25, 4\], got 9"):
        procedural_motion("punch", rig, speed=9)
    with pytest.raises(ValueError, match=r"reach must be in \[0.05, 0.3\d\d\] m for this rig, got 0.8"):
        procedural_motion("punch", rig, reach=0.8)
    with pytest.raises(ValueError, match=r"duration_s must be >= 2.133 s at speed 0.5, got 1.5"):
        procedural_motion("punch", rig, speed=0.5)
    with pytest.raises(ValueError, match=r"lean_deg must be in \[0, 30\], got 45"):
        procedural_motion("push", rig, lean_deg=45)
    with pytest.raises(ValueError, match=r"lean_deg must be in \[0, 20\], got -5"):
        procedural_motion("punch", rig, lean_deg=-5)
    with pytest.raises(ValueError, match=r"duration_s must be >= 1.822 s at speed 1.0, got 1.0"):
        procedural_motion("push", rig, duration_s=1.0)
    with pytest.raises(ValueError, match=r"height must be in \[0.02, 0.8\] m, got 1.5"):
        procedural_motion("jump", rig, height=1.5)
    with pytest.raises(ValueError, match=r"crouch_depth must be in \[0.03, 0.3\] m, got 0.5"):
        procedural_motion("jump", rig, crouch_depth=0.5)
    with pytest.raises(ValueError, match=r"duration_s must be >= 1\.\d{3} s for height 0.3 m and crouch_depth 0.15 m, got 1.0"):
        procedural_motion("jump", rig, duration_s=1.0)
    with pytest.raises(ValueError, match=r"reach must be in \[0.6, 0.97\], got 1.2"):
        procedural_motion("high_five", rig, reach=1.2)
    with pytest.raises(ValueError, match="side must be 'right' or 'left', got 'both'"):
        procedural_motion("high_five", rig, side="both")
    with pytest.raises(ValueError, match=r"duration_s must be >= 1.556 s at speed 1.0, got 1.0"):
        procedural_motion("high_five", rig, duration_s=1.0)
    for name in ("punch", "push", "high_five", "jump"):
        with pytest.raises(ValueError, match=f"motion '{name}' needs CMU-named joints"):
            procedural_motion(name, _tiny_rig())


# ----------------------------------------------------------------------------------------------
# Every new motion: rigid transforms, bone lengths, rest at both ends, nothing below the ground
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", ["punch_right", "punch_left", "push", "high_five_right", "jump"])
def test_rigid_bone_lengths_rest_ends(rig, motions, key):
    m = motions[key]
    times = np.linspace(0.0, m.duration_s, 50)
    s = m.sample(times)
    assert s.shape == (50, len(rig), 4, 4) and s.dtype == np.float32
    assert np.all(np.isfinite(s))
    r = s[..., :3, :3].astype(np.float64)
    assert np.abs(np.einsum("...ab,...ac->...bc", r, r) - np.eye(3)).max() < 2e-6
    assert np.abs(np.linalg.det(r) - 1.0).max() < 2e-6
    assert np.allclose(s[..., 3, :], [0, 0, 0, 1])
    # Starts and ends at rest.
    assert np.abs(s[0] - np.eye(4)).max() < 1e-5 and np.abs(s[-1] - np.eye(4)).max() < 1e-5
    # Bone lengths (parent head -> child head) preserved within 0.1 mm.
    heads = posed_heads(rig.heads, s)
    rest = np.linalg.norm(rig.heads[1:] - rig.heads[rig.parents[1:]], axis=1)
    d = np.linalg.norm(heads[:, 1:] - heads[:, rig.parents[1:]], axis=2)
    assert np.abs(d - rest).max() < 1e-4


@pytest.mark.parametrize("key", ["punch_right", "push", "high_five_right", "jump"])
def test_mesh_stays_above_ground(avatar, motions, key):
    m = motions[key]
    for t in np.linspace(0.0, m.duration_s, 31):
        y = lbs_numpy(avatar.mesh_vertices, avatar.mesh_skin_indices, avatar.mesh_skin_weights, m.skinning_transforms(float(t)))[:, 1]
        assert y.min() > -0.01, f"{key}: mesh below the ground at t = {t:.3f} s ({y.min():.4f} m)"


# ----------------------------------------------------------------------------------------------
# Punch
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("side", ["right", "left"])
def test_punch_extends_the_fist_forward(rig, motions, side):
    m = motions[f"punch_{side}"]
    s, o = ("Right", "Left") if side == "right" else ("Left", "Right")
    hand, other, shoulder = rig.index(f"{s}Hand"), rig.index(f"{o}Hand"), rig.index(f"{s}Arm")
    assert m.meta["side"] == side and m.meta["hand_joint"] == f"{s}Hand"
    reach = m.meta["reach_m"]
    assert 0.3 < reach < 0.36  # default: the arm 95 % extended
    t_hit = m.meta["strike_time_s"]
    p = _heads(rig, m, [t_hit])[0]
    dz = p[hand, 2] - rig.heads[hand, 2]
    assert dz >= 0.8 * reach and abs(dz - reach) < 1e-4  # IK hits the strike point
    assert abs(p[hand, 1] - rig.heads[shoulder, 1]) < 0.01, "fist at shoulder height"
    assert p[shoulder, 2] - rig.heads[shoulder, 2] > 0.03, "torso twist brings the punching shoulder forward"
    # Elbow nearly straight at the strike (> 140 deg between upper arm and forearm).
    elbow = rig.index(f"{s}ForeArm")
    u, f = p[shoulder] - p[elbow], p[hand] - p[elbow]
    assert np.degrees(np.arccos(u @ f / np.linalg.norm(u) / np.linalg.norm(f))) > 140.0
    # The other hand stays within 4 cm of its rest position over the whole punch.
    h = _heads(rig, m, np.linspace(0, m.duration_s, 121))
    assert np.linalg.norm(h[:, other] - rig.heads[other], axis=1).max() < 0.04
    # The strike is the furthest-forward instant of the fist (within one sample).
    assert h[:, hand, 2].max() - p[hand, 2] < 2e-3


def test_a_leaning_punch_reaches_deeper_only_while_it_strikes(rig, motions):
    """``lean_deg``: the torso leans forward with the extension, so the fist reaches further at the strike by
    the shoulder's forward shift, while the chamber (and so a target's first touch) is where it is without it."""
    plain, lean = motions["punch_right"], procedural_motion("punch", rig, lean_deg=15.0)
    hand, shoulder, foot = rig.index("RightHand"), rig.index("RightArm"), rig.index("RightFoot")
    p0, p1 = (_heads(rig, m, [m.meta["strike_time_s"]])[0] for m in (plain, lean))
    shift = (p1[shoulder] - p0[shoulder])[2]
    assert 0.07 < shift < 0.1  # 15 deg at the lower back: ~8.5 cm on Anny
    assert lean.meta["reach_m"] == pytest.approx(plain.meta["reach_m"] + shift, abs=0.01)
    assert p1[hand, 2] - p0[hand, 2] == pytest.approx(lean.meta["reach_m"] - plain.meta["reach_m"], abs=1e-4)
    assert abs(p1[hand, 1] - p0[hand, 1]) < 0.01  # still at shoulder height
    t_chamber = 0.25 * plain.duration_s
    c0, c1 = (_heads(rig, m, [t_chamber])[0] for m in (plain, lean))
    np.testing.assert_allclose(c1, c0, atol=1e-6)  # the chamber: no lean yet
    h = _heads(rig, lean, np.linspace(0.0, lean.duration_s, 121))
    assert np.abs(h[:, foot] - rig.heads[foot]).max() < 1e-6  # the legs stay at rest
    np.testing.assert_allclose(h[-1], rig.heads, atol=1e-5)  # back to rest at the end
    # Legs untouched.
    for leg in ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase"):
        assert np.allclose(h[:, rig.index(leg)], rig.heads[rig.index(leg)], atol=1e-6)


def test_punch_sides_mirror(rig, motions):
    r, left = motions["punch_right"], motions["punch_left"]
    t = r.meta["strike_time_s"]
    assert left.meta["strike_time_s"] == t
    hr, hl = _heads(rig, r, [t])[0], _heads(rig, left, [t])[0]
    for a, b in (("RightHand", "LeftHand"), ("RightForeArm", "LeftForeArm"), ("LeftHand", "RightHand")):
        pa, pb = hr[rig.index(a)], hl[rig.index(b)]
        assert np.allclose(pa * [-1, 1, 1], pb, atol=2e-3), (a, pa, pb)
    assert hl[rig.index("LeftHand"), 0] > 0.05 and hr[rig.index("RightHand"), 0] < -0.05


def test_punch_speed_and_reach(rig, motions):
    slow = motions["punch_right"]
    fast = procedural_motion("punch", rig, speed=2.0, reach=0.20)
    hand = rig.index("RightHand")

    def peak_speed(m):
        t = np.linspace(0, m.duration_s, int(m.duration_s * 600) + 1)
        return np.linalg.norm(np.gradient(_heads(rig, m, t)[:, hand], t, axis=0), axis=1).max()

    # Same path in half the time: twice the peak fist speed.
    same = procedural_motion("punch", rig, speed=1.0, reach=0.20)
    v_slow, ratio = peak_speed(slow), peak_speed(fast) / peak_speed(same)
    assert 1.8 < ratio < 2.2, ratio
    assert v_slow > 2.5, v_slow
    assert fast.meta["strike_time_s"] < slow.meta["strike_time_s"]
    p = _heads(rig, fast, [fast.meta["strike_time_s"]])[0, hand]
    assert abs(p[2] - rig.heads[hand, 2] - 0.20) < 1e-4


# ----------------------------------------------------------------------------------------------
# High five
# ----------------------------------------------------------------------------------------------
def test_high_five_raises_one_open_hand_forward_palm_out_and_mirrors(avatar, rig, motions):
    m, left = motions["high_five_right"], motions["high_five_left"]
    t = m.meta["contact_time_s"]
    assert m.meta["kind"] == "high_five" and m.meta["hand_joint"] == "RightHand" and left.meta["contact_time_s"] == t
    p = _heads(rig, m, [t])[0]
    hand, shoulder, other = rig.index("RightHand"), rig.index("RightArm"), rig.index("LeftHand")
    np.testing.assert_allclose(p[hand], m.meta["meet_point"], atol=1e-4)  # the IK reaches the meeting point
    assert p[hand, 1] - rig.heads[shoulder, 1] > 0.2, "hand above the shoulder"
    assert p[hand, 2] - rig.heads[hand, 2] > 0.2, "hand swung forward"
    # Fingers up, the hand's mesh plane (the palm) facing forward.
    fing = p[rig.index("RightFingerBase")] - p[hand]
    assert fing[1] / np.linalg.norm(fing) > 0.75, fing
    v = lbs_numpy(avatar.mesh_vertices, avatar.mesh_skin_indices, avatar.mesh_skin_weights, m.skinning_transforms(t))
    ids = [rig.index(n) for n in rig.joint_names if n.startswith("R") and ("Hand" in n or "Finger" in n or "Thumb" in n)]
    mask = np.isin(avatar.mesh_skin_indices[:, 0], ids) & (avatar.mesh_skin_weights[:, 0] > 0.5)
    normal = np.linalg.svd(v[mask] - v[mask].mean(0), full_matrices=False)[2][2]
    assert abs(normal[2]) > 0.75, normal
    # The meeting instant is the hand's furthest forward; the other arm and the legs stay at rest.
    h = _heads(rig, m, np.linspace(0, m.duration_s, 121))
    assert h[:, hand, 2].max() - p[hand, 2] < 2e-3
    assert np.allclose(h[:, other], rig.heads[other], atol=1e-6)
    assert np.allclose(h[:, rig.index("LeftToeBase")], rig.heads[rig.index("LeftToeBase")], atol=1e-6)
    # Mirrored: the left-handed motion is the right-handed one reflected in x = 0.
    hl = _heads(rig, left, [t])[0]
    for a, b in (("RightHand", "LeftHand"), ("RightForeArm", "LeftForeArm"), ("RightFingerBase", "LeftFingerBase")):
        assert np.allclose(p[rig.index(a)] * [-1, 1, 1], hl[rig.index(b)], atol=2e-3), (a, b)


# ----------------------------------------------------------------------------------------------
# Push
# ----------------------------------------------------------------------------------------------
def test_push_both_hands_forward_palms_out(avatar, rig, motions):
    m = motions["push"]
    t = m.meta["extend_time_s"]
    p = _heads(rig, m, [t])[0]
    lh, rh = rig.index("LeftHand"), rig.index("RightHand")
    for j in (lh, rh):
        assert p[j, 2] - rig.heads[j, 2] > 0.25, "hand pushed forward"
        assert p[j, 1] > rig.heads[j, 1] + 0.15, "hand raised to about chest height"
    assert np.allclose(p[lh] * [-1, 1, 1], p[rh], atol=1e-4), "symmetric"
    # Fingers point up (hand bone mostly +y), hands' mesh plane faces forward.
    s = m.skinning_transforms(t)
    v = lbs_numpy(avatar.mesh_vertices, avatar.mesh_skin_indices, avatar.mesh_skin_weights, s)
    for side in ("Left", "Right"):
        fing = p[rig.index(f"{side}FingerBase")] - p[rig.index(f"{side}Hand")]
        assert fing[1] / np.linalg.norm(fing) > 0.8
        ids = [rig.index(n) for n in rig.joint_names if n.startswith(side[0]) and ("Hand" in n or "Finger" in n or "Thumb" in n)]
        mask = np.isin(avatar.mesh_skin_indices[:, 0], ids) & (avatar.mesh_skin_weights[:, 0] > 0.5)
        pts = v[mask] - v[mask].mean(0)
        normal = np.linalg.svd(pts, full_matrices=False)[2][2]
        assert abs(normal[2]) > 0.75, normal
    # The lean: the neck goes forward with lean_deg, not at all with 0.
    neck = rig.index("Neck")
    upright = procedural_motion("push", rig, lean_deg=0.0)
    n0 = _heads(rig, upright, [upright.meta["extend_time_s"]])[0, neck]
    assert np.allclose(n0, rig.heads[neck], atol=1e-6)
    dz = p[neck, 2] - rig.heads[neck, 2]
    assert 0.05 < dz < 0.15, dz  # 10 deg over ~0.4 m of spine
    # Legs untouched.
    h = _heads(rig, m, np.linspace(0, m.duration_s, 41))
    assert np.allclose(h[:, rig.index("LeftToeBase")], rig.heads[rig.index("LeftToeBase")], atol=1e-6)


# ----------------------------------------------------------------------------------------------
# Jump
# ----------------------------------------------------------------------------------------------
def test_jump_ballistic_flight(rig, motions):
    m = motions["jump"]
    height, crouch = 0.30, 0.15
    t_to, t_ld, t_ap = m.meta["takeoff_time_s"], m.meta["landing_time_s"], m.meta["apex_time_s"]
    assert 0 < t_to < t_ap < t_ld < m.duration_s
    assert abs((t_ld - t_to) - 2 * np.sqrt(2 * height / G)) < 1e-9
    root = rig.index("Hips")
    toes = [rig.index("LeftToeBase"), rig.index("RightToeBase")]
    rest_toe_y = rig.heads[toes, 1]
    # Root parabola over the flight (inner 90 %): acceleration -g within 5 %, rise = height.
    tf = np.linspace(t_to + 0.05 * (t_ld - t_to), t_ld - 0.05 * (t_ld - t_to), 60)
    y = _heads(rig, m, tf)[:, root, 1]
    a2, a1, a0 = np.polyfit(tf, y, 2)
    assert abs(2 * a2 + G) < 0.05 * G, 2 * a2
    y_fit_apex = a0 - a1**2 / (4 * a2)
    p_to = _heads(rig, m, [t_to])[0]
    assert abs(y_fit_apex - p_to[root, 1] - height) < 0.01
    # Feet off the ground in flight, >= 0.8 height up at the apex.
    toe_y = _heads(rig, m, tf)[:, toes, 1]
    assert np.all(toe_y > rest_toe_y - 1e-3)
    apex_toes = _heads(rig, m, [t_ap])[0, toes, 1] - rest_toe_y
    assert apex_toes.min() >= 0.8 * height
    # Crouch: the root goes down by crouch_depth with the toes planted.
    t_all = np.linspace(0, m.duration_s, 401)
    h = _heads(rig, m, t_all)
    assert abs(h[:, root, 1].min() - (rig.heads[root, 1] - crouch)) < 2e-3
    ground = (t_all <= t_to) | (t_all >= t_ld)
    assert np.abs(h[ground][:, toes] - rig.heads[toes]).max() < 5e-3
    # Take-off speed ~ sqrt(2 g h) (finite difference just before take-off).
    t0 = np.array([t_to - 2e-3, t_to])
    v0 = np.diff(_heads(rig, m, t0)[:, root, 1])[0] / 2e-3
    assert abs(v0 - np.sqrt(2 * G * height)) < 0.05 * np.sqrt(2 * G * height)
    # Knees bend in the crouch (> 45 deg between thigh and shin).
    i = int(np.argmin(h[:, root, 1]))
    hip, knee, ankle = (rig.index(n) for n in ("LeftUpLeg", "LeftLeg", "LeftFoot"))
    th, sh = h[i, knee] - h[i, hip], h[i, ankle] - h[i, knee]
    assert np.degrees(np.arccos(th @ sh / np.linalg.norm(th) / np.linalg.norm(sh))) > 45.0
    # Back on the ground at the end.
    assert np.allclose(h[-1, toes], rig.heads[toes], atol=1e-6)


def test_jump_height_sets_flight_time(rig):
    m = procedural_motion("jump", rig, height=0.5, crouch_depth=0.2, duration_s=2.5)
    toes = [rig.index("LeftToeBase"), rig.index("RightToeBase")]
    t = np.linspace(0, m.duration_s, 2501)
    lift = _heads(rig, m, t)[:, toes, 1].min(axis=1) - rig.heads[toes, 1].max()
    airborne = t[lift > 2e-3]
    # Feet measurably off the ground for about the ballistic flight time 2 sqrt(2 h / g) = 0.639 s.
    assert abs((airborne[-1] - airborne[0]) - 2 * np.sqrt(2 * 0.5 / G)) < 0.03
    assert lift.max() >= 0.8 * 0.5
    root = rig.index("Hips")
    y = _heads(rig, m, t)[:, root, 1] - rig.heads[root, 1]
    assert abs(y.min() + 0.2) < 2e-3
    assert abs(y.max() - (0.5 + m.meta["takeoff_root_height_m"])) < 2e-3
