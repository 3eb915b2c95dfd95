"""Motions: keyframe interpolation, forward kinematics, procedural motions (kick, idle, walk)."""

from __future__ import annotations

import numpy as np
import pytest

from gaussians import (
    KeyframedMotion,
    Rig,
    forward_kinematics,
    joint_rotations,
    kick_contact,
    kick_contact_point,
    procedural_motion,
)
from gaussians.core.skinning import lbs_numpy, posed_heads


def chain_rig() -> Rig:
    """A 4-joint test rig: root -> a -> b, root -> c."""
    heads = np.float32([[0, 1, 0], [0.2, 1, 0], [0.2, 0.6, 0.1], [-0.2, 1.0, 0]])
    tails = np.float32([[0, 1.2, 0], [0.2, 0.6, 0.1], [0.2, 0.2, 0.1], [-0.2, 0.5, 0]])
    rest = np.tile(np.eye(4, dtype=np.float32), (4, 1, 1))
    rest[:, :3, 3] = heads
    return Rig(["root", "a", "b", "c"], np.int32([-1, 0, 1, 0]), rest, tails)


KEYS = [
    (0.0, {}, None),
    (0.5, {"a": ((1, 0, 0), -70.0), "b": ((1, 0, 0), 40.0), "root": ((0, 1, 0), 10.0)}, (0.0, 0.02, 0.1)),
    (1.2, {"a": [((1, 0, 0), 30.0), ((0, 0, 1), 20.0)], "c": ((0, 1, 1), 90.0)}, (0.1, 0.0, 0.0)),
    (2.0, {"b": ((1, 0, 0), 120.0)}, None),
]


def _is_rotation(m: np.ndarray) -> bool:
    r = m[..., :3, :3].astype(np.float64)
    eye = np.einsum("...ab,...ac->...bc", r, r)
    return bool(np.allclose(eye, np.eye(3), atol=2e-6) and np.allclose(np.linalg.det(r), 1, atol=2e-6)
                and np.allclose(m[..., 3, :], [0, 0, 0, 1]))


@pytest.mark.parametrize("interp", ["slerp", "catmull_rom"])
def test_keyframes_exact_and_proper_rotations_between(interp):
    rig = chain_rig()
    m = KeyframedMotion(rig, KEYS, interpolation=interp)
    assert m.num_joints == 4 and m.duration_s == 2.0
    for t, spec, root in KEYS:
        expected = forward_kinematics(rig, joint_rotations(rig, spec), None if root is None else np.asarray(root))
        assert np.allclose(m.skinning_transforms(t), expected, atol=1e-6)
    times = np.linspace(-0.5, 2.5, 97)
    s = m.sample(times)
    assert s.shape == (97, 4, 4, 4) and s.dtype == np.float32
    assert _is_rotation(s)
    # Held before the start and after the end.
    assert np.allclose(m.skinning_transforms(-1.0), m.skinning_transforms(0.0))
    assert np.allclose(m.skinning_transforms(5.0), m.skinning_transforms(2.0))
    # sample() == skinning_transforms() at every time.
    assert np.allclose(s[40], m.skinning_transforms(float(times[40])), atol=1e-7)
    # Continuity: small time steps give small changes.
    fine = m.sample(np.linspace(0, 2, 2001))
    assert np.abs(np.diff(fine, axis=0)).max() < 0.02


def test_slerp_midpoint_is_half_angle():
    rig = chain_rig()
    m = KeyframedMotion(rig, [(0.0, {}, None), (1.0, {"a": ((1, 0, 0), 80.0)}, (0.0, 0.2, 0.0))])
    s = m.skinning_transforms(0.5)
    assert np.allclose(s[1], forward_kinematics(rig, joint_rotations(rig, {"a": ((1, 0, 0), 40.0)}), np.array([0, 0.1, 0.0]))[1], atol=1e-6)


def test_fk_semantics_and_bone_lengths():
    rig = chain_rig()
    s = forward_kinematics(rig, joint_rotations(rig, {"a": ((1, 0, 0), -90.0)}))
    # Rotating "a" by -90 deg about world x swings its child forward (+z) to hip height.
    b = s[2] @ np.append(rig.heads[2], 1)
    assert np.allclose(b[:3], [0.2, 1.0 + 0.1, 0.4], atol=1e-6)
    # The joint's own pivot does not move.
    assert np.allclose(s[1] @ np.append(rig.heads[1], 1), np.append(rig.heads[1], 1), atol=1e-6)
    m = KeyframedMotion(rig, KEYS, interpolation="catmull_rom")
    h = m.joint_positions(np.linspace(0, 2, 50))
    # Child heads keep their distance to the parent heads.
    rest = np.linalg.norm(rig.heads[1:] - rig.heads[rig.parents[1:]], axis=1)
    d = np.linalg.norm(h[:, 1:] - h[:, rig.parents[1:]], axis=2)
    assert np.allclose(d, rest, atol=1e-6)


def test_keyframe_errors():
    rig = chain_rig()
    with pytest.raises(ValueError, match="strictly increasing"):
        KeyframedMotion(rig, [(0.0, {}, None), (0.0, {}, None)])
    with pytest.raises(ValueError, match=r"keyframes\[1\]: joint must be one of .* got 'knee'"):
        KeyframedMotion(rig, [(0.0, {}, None), (1.0, {"knee": ((1, 0, 0), 5.0)}, None)])
    with pytest.raises(ValueError, match="axis of 'a' must be a non-zero 3-vector"):
        KeyframedMotion(rig, [(0.0, {"a": ((0, 0, 0), 5.0)}, None)])
    with pytest.raises(ValueError, match="root_offset_m must be a finite 3-vector"):
        KeyframedMotion(rig, [(0.0, {}, (1.0, 2.0))])
    with pytest.raises(ValueError, match="interpolation must be 'slerp' or 'catmull_rom'"):
        KeyframedMotion(rig, KEYS, interpolation="cubic")
    with pytest.raises(ValueError, match="at least one"):
        KeyframedMotion(rig, [])
    with pytest.raises(ValueError, match="local_rotations must have shape"):
        forward_kinematics(rig, np.zeros((3, 3, 3)))


# ----------------------------------------------------------------------------------------------
# Procedural motions on the Anny rig
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def kick(avatar):
    return procedural_motion("kick", avatar.rig)


def test_procedural_registry_errors(avatar):
    with pytest.raises(ValueError, match=r"motion name must be one of \['high_five', 'idle', 'jump', 'kick', 'punch', 'push', 'walk_in_place'\], got 'dance'"):
        procedural_motion("dance", avatar.rig)
    with pytest.raises(ValueError, match=r"parameters must be among \['side', 'duration_s', 'height', 'reach'\], got unknown \['speed'\]"):
        procedural_motion("kick", avatar.rig, speed=3)
    with pytest.raises(ValueError, match="side must be 'right' or 'left'"):
        procedural_motion("kick", avatar.rig, side="middle")
    with pytest.raises(ValueError, match="needs CMU-named joints"):
        procedural_motion("kick", chain_rig())


def test_idle_holds_rest(avatar):
    m = procedural_motion("idle", avatar.rig, duration_s=1.5)
    assert m.duration_s == 1.5
    s = m.sample(np.linspace(0, 2, 7))
    assert np.allclose(s, np.eye(4), atol=1e-7)


def _foot_vertices(avatar, side):
    rig = avatar.rig
    ids = [rig.index(f"{side}Foot"), rig.index(f"{side}ToeBase"), rig.index(f"{side}Leg")]
    return np.isin(avatar.mesh_skin_indices[:, 0], ids)


def test_kick_contact_fast_forward_in_front(avatar, kick):
    rig = avatar.rig
    assert kick.duration_s >= 2.0
    assert kick.meta["side"] == "right"
    c = kick_contact(rig, kick)
    assert c.joint == "RightToeBase"
    assert np.array_equal(kick_contact_point(rig, kick), c.point) and c.point.shape == (3,) and c.point.dtype == np.float32
    rest_toe = rig.heads[rig.index("RightToeBase")]
    assert c.point[2] > rig.tails[rig.index("RightToeBase")][2] + 0.02, "contact in front of the rest toes"
    assert abs(c.point[0] - rest_toe[0]) < 1e-4, "the leg swings in its sagittal plane"
    assert 0.03 < c.point[1] < 0.25, "about foot height"
    assert c.velocity[2] > 5.0 and c.velocity[2] > 3 * abs(c.velocity[1]), "moving fast forward"
    assert abs(c.time_s - kick.meta["contact_key_time_s"]) < 0.1
    ball = c.ball_center(0.11)
    assert np.allclose(ball, [c.point[0], 0.11, c.point[2] + 0.11])
    # A ball there does not touch the avatar at rest.
    gap = np.linalg.norm(avatar.mesh_vertices - ball, axis=1).min() - 0.11
    assert gap > 0.05
    # Near contact (+-20 ms) the toe keeps moving forward fast, and it is the fastest instant.
    times = np.linspace(c.time_s - 0.02, c.time_s + 0.02, 9)
    toe = posed_heads(rig.heads, kick.sample(times))[:, rig.index("RightToeBase")]
    assert np.all(np.diff(toe[:, 2]) / np.diff(times) > 4.0)


def test_kick_is_plausible(avatar, kick):
    rig = avatar.rig
    times = np.linspace(0, kick.duration_s, 121)
    s = kick.sample(times)
    heads = posed_heads(rig.heads, s)
    assert _is_rotation(s)
    # Starts and ends at rest.
    assert np.allclose(s[0], np.eye(4), atol=1e-6) and np.allclose(s[-1], np.eye(4), atol=1e-6)
    # Knee bends during the wind-up (foot behind and up).
    hip, knee, ankle = (rig.index(n) for n in ("RightUpLeg", "RightLeg", "RightFoot"))
    thigh = heads[:, knee] - heads[:, hip]
    shin = heads[:, ankle] - heads[:, knee]
    bend = np.degrees(np.arccos(np.einsum("ti,ti->t", thigh, shin) / np.linalg.norm(thigh, axis=1) / np.linalg.norm(shin, axis=1)))
    wind = np.argmin(heads[:, ankle, 2])  # foot furthest back
    assert times[wind] < kick.meta["contact_key_time_s"]
    assert bend[wind] > 60.0 and heads[wind, ankle, 1] > 0.3
    # The standing foot stays planted; no part of the body goes below the ground.
    left_ankle = rig.index("LeftFoot")
    assert np.allclose(heads[:, left_ankle], rig.heads[left_ankle], atol=1e-6)
    for i in range(0, len(times), 4):
        y = lbs_numpy(avatar.mesh_vertices, avatar.mesh_skin_indices, avatar.mesh_skin_weights, s[i])[:, 1]
        assert y.min() > -0.01, f"below ground at t = {times[i]:.2f} s"
    # Arms counter-swing: between wind-up and follow-through the right hand goes back, the left forward.
    c = kick_contact(rig, kick)
    after = np.searchsorted(times, c.time_s + 0.15)
    lh, rh = rig.index("LeftHand"), rig.index("RightHand")
    assert heads[after, lh, 2] - heads[wind, lh, 2] > 0.05
    assert heads[after, rh, 2] - heads[wind, rh, 2] < -0.05
    # Bone lengths preserved over the whole motion.
    rest = np.linalg.norm(rig.heads[1:] - rig.heads[rig.parents[1:]], axis=1)
    d = np.linalg.norm(heads[:, 1:] - heads[:, rig.parents[1:]], axis=2)
    assert np.allclose(d, rest, atol=1e-5)


def test_left_kick_mirrors_right(avatar, kick):
    rig = avatar.rig
    left = procedural_motion("kick", rig, side="left", duration_s=3.0)
    assert left.duration_s == 3.0
    cl, cr = kick_contact(rig, left), kick_contact(rig, kick)
    assert cl.joint == "LeftToeBase" and cl.point[0] > 0.1 and cr.point[0] < -0.1
    assert abs(cl.point[2] - cr.point[2]) < 0.02 and abs(cl.point[1] - cr.point[1]) < 0.02
    assert cl.velocity[2] < cr.velocity[2]  # the slower kick is slower


def test_kick_height_parameter(avatar):
    rig = avatar.rig
    high = procedural_motion("kick", rig, height=0.2)
    t = high.meta["contact_key_time_s"]
    toe = posed_heads(rig.heads, high.sample([t]))[0, rig.index("RightToeBase")]
    assert abs(toe[1] - 0.2) < 1e-3 and abs(toe[2] - 0.2) < 1e-3
    with pytest.raises(ValueError, match=r"height must be in \[0.04, 0.4\] m, got 0.9"):
        procedural_motion("kick", rig, height=0.9)


def test_walk_in_place_alternates(avatar):
    rig = avatar.rig
    m = procedural_motion("walk_in_place", rig, duration_s=2.0, period_s=1.0)
    assert m.duration_s >= 2.0
    times = np.linspace(0, 2.0, 81)
    heads = posed_heads(rig.heads, m.sample(times))
    la, ra = rig.index("LeftFoot"), rig.index("RightFoot")
    lift_l = heads[:, la, 1] - rig.heads[la, 1]
    lift_r = heads[:, ra, 1] - rig.heads[ra, 1]
    assert lift_l.max() > 0.1 and lift_r.max() > 0.1
    assert np.all(np.minimum(lift_l, lift_r) < 0.02), "one foot stays down"
    assert abs(times[np.argmax(lift_l)] - times[np.argmax(lift_r)]) > 0.3
