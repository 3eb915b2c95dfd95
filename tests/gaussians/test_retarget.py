"""Sampled motions, BVH -> rig retargeting (the Anny cmu_mb rig, the real CMU clips), Anny's walk cycle."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from gaussians import Rig, forward_kinematics, joint_rotations
from gaussians.core.skinning import posed_heads
from gaussians.motion.bvh import euler_from_matrices, euler_matrices, global_positions, read_bvh, slice_frames
from gaussians.motion.retarget import CMU_TO_ANNY_CMU_MB, SampledMotion, bvh_motion, default_joint_map, retarget_bvh


def chain_rig() -> Rig:
    """root -> a -> b, root -> c."""
    heads = np.float32([[0, 1, 0], [0.2, 1, 0], [0.2, 0.6, 0.1], [-0.2, 1.0, 0]])
    tails = np.float32([[0, 1.2, 0], [0.2, 0.6, 0.1], [0.2, 0.2, 0.1], [-0.2, 0.5, 0]])
    rest = np.tile(np.eye(4, dtype=np.float32), (4, 1, 1))
    rest[:, :3, 3] = heads
    return Rig(["root", "a", "b", "c"], np.int32([-1, 0, 1, 0]), rest, tails)


def bone_length_error(rig: Rig, s: np.ndarray) -> float:
    """Max | |head_child - head_parent| (posed) - (rest) | [m] over frames and bones."""
    h = posed_heads(rig.heads, s)
    par = rig.parents
    kids = np.flatnonzero(par >= 0)
    rest = np.linalg.norm(rig.heads[kids] - rig.heads[par[kids]], axis=1)
    posed = np.linalg.norm(h[..., kids, :] - h[..., par[kids], :], axis=-1)
    return float(np.abs(posed - rest).max())


@pytest.fixture(scope="module")
def chain_motion():
    rig = chain_rig()
    times = np.array([0.0, 0.5, 1.0])
    specs = [{}, {"a": ((1, 0, 0), -80.0), "root": ((0, 1, 0), 30.0)}, {"a": ((1, 0, 0), 40.0), "b": ((0, 0, 1), 60.0)}]
    offsets = np.array([[0, 0, 0], [0, 0.1, 0.3], [0.2, 0.0, 0.6]])
    s = np.stack([forward_kinematics(rig, joint_rotations(rig, sp), off) for sp, off in zip(specs, offsets)])
    return rig, times, s


# ------------------------------------------------------------------------------------------------
# SampledMotion
# ------------------------------------------------------------------------------------------------


def test_sampled_exact_at_samples_and_rigid_between(chain_motion):
    rig, times, s = chain_motion
    m = SampledMotion(rig, times, s)
    assert m.num_joints == 4 and m.duration_s == 1.0
    for t, expected in zip(times, s):
        assert np.array_equal(m.skinning_transforms(float(t)), expected)
    assert np.array_equal(m.sample(times), s)
    fine = m.sample(np.linspace(0, 1, 201))
    assert fine.dtype == np.float32 and fine.shape == (201, 4, 4, 4)
    assert bone_length_error(rig, fine) < 1e-6
    assert np.abs(np.diff(fine, axis=0)).max() < 0.05, "continuous"
    # Joint a's rotation relative to the root is slerped: half way at the midpoint.
    mid = m.skinning_transforms(0.25).astype(np.float64)
    rel = np.linalg.inv(mid[0]) @ mid[1]
    angle = math.degrees(math.acos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(40.0, abs=1e-3)


def test_sampled_end_modes(chain_motion):
    rig, times, s = chain_motion
    hold = SampledMotion(rig, times, s, end="hold")
    assert np.array_equal(hold.skinning_transforms(5.0), s[-1]) and np.array_equal(hold.skinning_transforms(-1.0), s[0])
    assert hold.driven(5.0) and hold.driven(0.5)
    stop = SampledMotion(rig, times, s, end="stop")
    assert np.array_equal(stop.skinning_transforms(3.0), s[-1])
    assert stop.driven(0.0) and stop.driven(1.0) and not stop.driven(1.01)
    loop = SampledMotion(rig, times, s, end="loop")
    assert loop.driven(100.0)
    assert np.allclose(loop.skinning_transforms(1.25), loop.skinning_transforms(0.25), atol=1e-7)
    assert np.array_equal(loop.skinning_transforms(2.0), s[0]) and np.array_equal(loop.skinning_transforms(2.5), s[1])
    offset = np.array([0.0, 0.0, 0.6])
    walk = SampledMotion(rig, times, s, end="loop", loop_offset=offset)
    a, b = walk.skinning_transforms(0.3), walk.skinning_transforms(2.3)
    assert np.allclose(b[:, :3, :3], a[:, :3, :3], atol=1e-7) and np.allclose(b[:, :3, 3], a[:, :3, 3] + 2 * offset, atol=1e-6)
    with pytest.raises(ValueError, match=r"end must be one of \['hold', 'loop', 'stop'\], got 'bounce'"):
        SampledMotion(rig, times, s, end="bounce")
    with pytest.raises(ValueError, match="times must be finite and strictly increasing"):
        SampledMotion(rig, times[::-1], s)
    with pytest.raises(ValueError, match=r"transforms must have shape \(3, 4, 4, 4\)"):
        SampledMotion(rig, times, s[:, :3])


def test_importing_gaussians_stays_numpy_only():
    code = "import sys, gaussians, gaussians.motion.bvh, gaussians.motion.retarget, gaussians.motion.anny_walk; " \
           "bad = [m for m in ('torch', 'anny', 'warp', 'scipy', 'yaml') if m in sys.modules]; assert not bad, bad"  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------------------------------------------------
# Retargeting the real clips onto the Anny cmu_mb rig
# ------------------------------------------------------------------------------------------------

FEET = ("LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase")


@pytest.fixture(scope="session")
def anny_rig():
    pytest.importorskip("anny")
    pytest.importorskip("torch")
    from gaussians.avatars.anny import cached_anny_avatar

    return cached_anny_avatar().rig


@pytest.fixture(scope="module")
def walk_path(shared_data):
    return shared_data / "bvh" / "02_01_walk.bvh"


@pytest.fixture(scope="module")
def walk30(anny_rig, walk_path):
    return bvh_motion(walk_path, anny_rig, fps=30)


def test_walk_retarget_keeps_bone_lengths_and_frame_count(anny_rig, walk30):
    m = walk30
    assert len(m.times) == 86 and m.fps == pytest.approx(30.0)  # frames 1..343 at 120 fps -> 2.85 s
    assert m.duration_s == pytest.approx(85 / 30)
    assert m.transforms.shape == (86, 31, 4, 4) and m.transforms.dtype == np.float32
    err = bone_length_error(anny_rig, m.transforms)
    assert err < 1e-5, err
    # Also between the samples.
    assert bone_length_error(anny_rig, m.sample(np.linspace(0, m.duration_s, 257))) < 1e-5


def test_walk_bone_directions_follow_the_capture(anny_rig, walk_path, walk30):
    """Every mapped rig bone points along its BVH bone (after the reported yaw turns)."""
    clip = read_bvh(walk_path)
    from gaussians.motion.bvh import resample

    p = global_positions(resample(slice_frames(clip, 1), 30.0))
    meta = walk30.meta
    yaw = math.radians(meta["rest_yaw_deg"] - meta["heading_deg"])
    w = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    h = posed_heads(anny_rig.heads, walk30.transforms)
    inv = {v: k for k, v in CMU_TO_ANNY_CMU_MB.items()}
    worst = 0.0
    for j, name in enumerate(anny_rig.joint_names):
        par = anny_rig.parents[j]
        bvh_vec = (p[:, clip.index(inv[name])] - p[:, clip.index(inv[anny_rig.joint_names[par]])]) @ w.T if par >= 0 else None
        if bvh_vec is None or np.linalg.norm(bvh_vec, axis=1).min() < 1e-6:
            continue  # root, and CMU bones of zero length
        rig_vec = h[:, j] - h[:, par]
        cos = np.sum(rig_vec * bvh_vec, 1) / np.linalg.norm(rig_vec, axis=1) / np.linalg.norm(bvh_vec, axis=1)
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max()))
    assert worst < 0.05, worst


def test_walk_root_trajectory_forward_and_continuous(anny_rig, walk30):
    h = posed_heads(anny_rig.heads, walk30.transforms)
    root = h[:, anny_rig.index("Hips")]
    assert np.allclose(root[0, [0, 2]], 0, atol=1e-6), "starts above the origin"
    assert abs(root[0, 1] - anny_rig.heads[0, 1]) < 0.05, "at the avatar's own hip height"
    steps = np.linalg.norm(np.diff(root, axis=0), axis=1)
    assert steps.max() < 0.05, steps.max()
    walked = root[-1, 2] - root[0, 2]
    # The clip is a ~1.05 m/s walk over 2.85 s (the capture: 3.36 m, scaled to Anny's shorter legs).
    assert 2.4 < walked < 3.4, walked
    assert np.abs(root[:, 0]).max() < 0.15, "straight along +z"
    assert np.all(np.diff(root[:, 2]) > 0), "never walks backwards"


def test_walk_feet_near_the_ground(anny_rig, walk30):
    h = posed_heads(anny_rig.heads, walk30.transforms)
    feet = h[:, [anny_rig.index(n) for n in FEET], 1]
    lowest = feet.min(axis=1)  # per frame, the lowest foot joint head
    assert -0.03 < lowest.min() < 0.03, lowest.min()  # rest: toe-base head 0.024 m, ankle 0.071 m
    assert 0.0 < np.median(lowest) < 0.06
    assert lowest.max() < 0.08, "one foot always near the ground while walking"


def test_walk_heading_and_yaw(anny_rig, walk_path, walk30):
    """A clip going along -z (rotated by 180 deg) retargets to the same +z walk; yaw_deg turns it."""
    clip = read_bvh(walk_path)
    frames = clip.frames.copy()
    turn = euler_matrices([[180.0]], "Y")[0]
    rot = euler_matrices(frames[1:, 3:6], "ZYX")
    frames[1:, 3:6] = euler_from_matrices(turn @ rot, "ZYX")
    frames[1:, :3] = frames[1:, :3] @ turn.T
    clip.frames = frames
    back = retarget_bvh(clip, anny_rig, fps=30)
    assert abs(abs(back.meta["heading_deg"] - walk30.meta["heading_deg"]) - 180) < 1e-6
    assert np.abs(back.transforms - walk30.transforms).max() < 1e-4
    side = bvh_motion(walk_path, anny_rig, fps=30, yaw_deg=90.0)
    root = posed_heads(anny_rig.heads, side.transforms)[:, 0]
    assert root[-1, 0] > 2.4 and abs(root[-1, 2]) < 0.15, "yaw 90 deg: walks along +x"
    keep = bvh_motion(walk_path, anny_rig, fps=30, heading="keep")
    assert abs(keep.meta["heading_deg"]) < 1e-12 and keep.meta["travel_deg"] == pytest.approx(walk30.meta["travel_deg"])


def test_jumps_retarget(anny_rig, shared_data):
    m = bvh_motion(shared_data / "bvh" / "01_01_forward_jumps.bvh", anny_rig, fps=30, end="stop")
    assert len(m.times) == int(np.floor(2751 / 120.0005 * 30 + 1e-6)) + 1
    assert bone_length_error(anny_rig, m.transforms) < 1e-5
    h = posed_heads(anny_rig.heads, m.transforms)
    root = h[:, 0]
    assert np.linalg.norm(np.diff(root, axis=0), axis=1).max() < 0.12  # ~3.5 m/s at most
    assert root[-1, 2] - root[0, 2] > 2.0, "jumps forward along +z"
    feet = h[:, [anny_rig.index(n) for n in FEET], 1]
    assert feet.min() > -0.04, feet.min()
    assert m.driven(m.duration_s) and not m.driven(m.duration_s + 0.1)


def test_joint_map_errors(anny_rig, walk_path):
    clip = read_bvh(walk_path)
    identity = {n: n for n in clip.joint_names}  # CMU's LeftHandIndex1 is LeftHandFinger1 in the rig
    with pytest.raises(ValueError, match=r"rig joints \['LeftHandIndex1', 'RightHandIndex1'\] are not in the rig"):
        retarget_bvh(clip, anny_rig, identity)
    bad = dict(CMU_TO_ANNY_CMU_MB, LeftElbow="LeftForeArm")
    with pytest.raises(ValueError, match=r"BVH joints \['LeftElbow'\] are not in the clip"):
        retarget_bvh(clip, anny_rig, bad)
    partial = {k: v for k, v in CMU_TO_ANNY_CMU_MB.items() if "Hand" not in v}
    with pytest.raises(ValueError, match=r"required rig joints \['LeftHand', 'RightHand'\] are not mapped"):
        retarget_bvh(clip, anny_rig, partial, required=["Hips", "LeftHand", "RightHand"])
    with pytest.raises(ValueError, match=r"required rig joints \['Hips'\] are not mapped"):
        retarget_bvh(clip, anny_rig, {"LeftUpLeg": "LeftUpLeg"})
    # A partial map is fine otherwise: unmapped joints follow their parents.
    m = retarget_bvh(clip, anny_rig, partial, end_frame=20)
    s = m.transforms
    for child, parent in (("LeftHand", "LeftForeArm"), ("LeftHandFinger1", "LeftFingerBase")):
        assert np.array_equal(s[:, anny_rig.index(child), :3, :3], s[:, anny_rig.index(parent), :3, :3])
    with pytest.raises(ValueError, match="joint_map must be given for this rig"):
        default_joint_map(chain_rig())
    assert default_joint_map(anny_rig)["LeftHandIndex1"] == "LeftHandFinger1"


# ------------------------------------------------------------------------------------------------
# Finger and thumb channels (real mocap: noisy; the rig's hand must not fold through itself)
# ------------------------------------------------------------------------------------------------

CMU_FINGERS = ("LeftFingerBase", "LeftHandIndex1", "LThumb", "RightFingerBase", "RightHandIndex1", "RThumb")


def _with_finger_channels(clip, values):
    """A copy of ``clip`` whose finger and thumb rotation channels are ``values(frames, channels)`` [deg]
    after the reference frame 0."""
    import copy

    out = copy.deepcopy(clip)
    for name in CMU_FINGERS:
        j = clip.index(name)
        c0, n = clip.channel_start[j], len(clip.channels[j])
        out.frames[1:, c0 : c0 + n] = values(clip.num_frames - 1, n)
    return out


def _hand_motion(avatar, s: np.ndarray, side: str = "Left") -> dict:
    """The LBS targets of the Gaussians skinned mostly (> 50 %) to one hand and its fingers under ``s``:
    the largest distance to the wrist [m], speed relative to the wrist [m/s] at 30 fps, and change of
    their distances to each other against the rest pose [m] (a hand folding through itself)."""
    from gaussians.core.skinning import lbs_numpy

    rig = avatar.rig
    joints = [rig.index(n) for n in (f"{side}Hand", f"{side}FingerBase", f"{side}HandFinger1", f"{side[0]}Thumb")]
    on_hand = (np.isin(avatar.skin_indices, joints) * avatar.skin_weights).sum(axis=1) > 0.5
    x = avatar.cloud.means[on_hand]
    wrist = posed_heads(rig.heads, s)[:, joints[0]]
    rel = np.stack([lbs_numpy(x, avatar.skin_indices[on_hand], avatar.skin_weights[on_hand], s[t]) for t in range(len(s))])
    rel = rel - wrist[:, None]
    pair = lambda p: np.linalg.norm(p[:, None] - p[None, ::5], axis=-1)  # noqa: E731
    rest = pair(x - rig.heads[joints[0]])
    return {"rest_reach_m": float(np.linalg.norm(x - rig.heads[joints[0]], axis=1).max()),
            "reach_m": float(np.linalg.norm(rel, axis=-1).max()),
            "speed_mps": float(np.linalg.norm(np.diff(rel, axis=0), axis=-1).max() * 30.0),
            "fold_m": float(max(np.abs(pair(p) - rest).max() for p in rel))}


def test_finger_joints_of_the_rigs(anny_rig):
    from gaussians.motion.retarget import finger_joints

    assert [anny_rig.joint_names[j] for j in finger_joints(anny_rig)] == [
        "LThumb", "LeftFingerBase", "LeftHandFinger1", "RThumb", "RightFingerBase", "RightHandFinger1"]
    assert finger_joints(chain_rig()) == []


def test_real_clips_keep_their_finger_motion(anny_rig, walk_path, walk30, shared_data):
    """The CMU clips stay within the finger limits (<= 66 deg from the T-pose, <= 540 deg/s at 30 fps): unchanged."""
    clip = read_bvh(walk_path)
    free = retarget_bvh(clip, anny_rig, fps=30, finger_max_deg=None, finger_max_dps=None)
    np.testing.assert_array_equal(walk30.transforms, free.transforms)
    assert walk30.meta["fingers_limited"] == {} and walk30.meta["fingers_ignored"] == [] and walk30.meta["ignored_bvh"] == []
    jumps = bvh_motion(shared_data / "bvh" / "01_01_forward_jumps.bvh", anny_rig, fps=30, start_frame=161, end_frame=721)
    assert jumps.meta["fingers_limited"] == {} and jumps.meta["fingers_ignored"] == []
    # At the file's 120 fps, single-frame glitches of the thumbs and finger bases are slowed, not dropped.
    fast = retarget_bvh(clip, anny_rig)
    assert fast.meta["fingers_ignored"] == []
    assert all(v["slowed"] <= 5 and v["clamped"] == 0 for v in fast.meta["fingers_limited"].values())


def test_noisy_finger_channels_are_ignored_and_the_hand_keeps_its_shape(avatar, walk_path, walk30, caplog):
    """Random finger / thumb angles every frame (+-180 deg) would fold the hand and shake it at 9 m/s; by default
    they are taken as noise (a warning names them) and the hand moves as with the fingers at rest."""
    rig = avatar.rig
    rng = np.random.default_rng(0)
    noisy = _with_finger_channels(read_bvh(walk_path), lambda t, n: rng.uniform(-180.0, 180.0, (t, n)))
    clean = _hand_motion(avatar, walk30.transforms)
    wild = _hand_motion(avatar, retarget_bvh(noisy, rig, fps=30, finger_max_deg=None, finger_max_dps=None).transforms)
    assert wild["speed_mps"] > 5.0 and wild["fold_m"] > 0.12, wild  # what the limits are for
    with caplog.at_level("WARNING", logger="gaussians.motion.retarget"):
        m = retarget_bvh(noisy, rig, fps=30)
    assert sorted(m.meta["fingers_ignored"]) == sorted(["LThumb", "LeftFingerBase", "LeftHandFinger1", "RThumb",
                                                         "RightFingerBase", "RightHandFinger1"])
    assert "taken as noise and ignored" in caplog.text and "LeftFingerBase" in caplog.text
    hand = _hand_motion(avatar, m.transforms)
    assert hand["reach_m"] < hand["rest_reach_m"] + 0.01, hand  # within the hand's own reach of the wrist
    assert hand["speed_mps"] < 1.2 * clean["speed_mps"], (hand, clean)  # clean walk: 1.1 m/s
    assert hand["fold_m"] < 0.03, hand  # clean walk: 0.033 m, fingers at rest 0.022 m
    # The fingers keep their reference pose: as with finger_max_deg=0.
    rest = retarget_bvh(noisy, rig, fps=30, finger_max_deg=0.0, finger_max_dps=None)
    np.testing.assert_allclose(m.transforms, rest.transforms, atol=1e-6)


def test_finger_bends_beyond_the_range_are_clamped(avatar, walk_path, caplog):
    """A steady 150 deg finger bend (past any hand) is shortened to finger_max_deg along its own arc."""
    from gaussians.core.geometry import quat_from_matrix

    rig = avatar.rig
    bent = _with_finger_channels(read_bvh(walk_path), lambda t, n: np.tile([0.0, 0.0, 150.0], (t, 1))[:, :n])
    with caplog.at_level("INFO", logger="gaussians.motion.retarget"):
        m = retarget_bvh(bent, rig, fps=30, end_frame=120)
    assert m.meta["fingers_ignored"] == [] and "limited to 90.0 deg from the reference pose" in caplog.text
    assert all(v["clamped"] == len(m.times) for v in m.meta["fingers_limited"].values()), m.meta["fingers_limited"]
    ref = retarget_bvh(bent, rig, fps=30, end_frame=120, finger_max_deg=0.0, finger_max_dps=None).transforms
    for name in ("LeftFingerBase", "LThumb", "RightHandFinger1"):
        j, par = rig.index(name), rig.parents[rig.index(name)]
        local = lambda s: np.swapaxes(s[:, par, :3, :3], -1, -2) @ s[:, j, :3, :3]  # noqa: E731
        turn = np.degrees(2 * np.arccos(np.clip(quat_from_matrix(np.swapaxes(local(ref), -1, -2) @ local(m.transforms))[:, 0], -1, 1)))
        assert turn.max() < 90.0 + 1e-3 and turn.min() > 89.0, (name, turn.min(), turn.max())
    hand = _hand_motion(avatar, m.transforms)
    assert hand["reach_m"] < hand["rest_reach_m"] + 0.01, hand
    with pytest.raises(ValueError, match=r"finger_max_deg must be None or a number of degrees in \[0, 180\], got 200"):
        retarget_bvh(bent, rig, finger_max_deg=200)
    with pytest.raises(ValueError, match="finger_max_dps must be None or a number of degrees per second > 0, got 0"):
        retarget_bvh(bent, rig, finger_max_dps=0)


def test_bvh_joints_without_a_rig_joint_are_named_once(anny_rig, walk_path, caplog):
    clip = read_bvh(walk_path)
    partial = {k: v for k, v in CMU_TO_ANNY_CMU_MB.items() if "Thumb" not in k}
    with caplog.at_level("INFO", logger="gaussians.motion.retarget"):
        m = retarget_bvh(clip, anny_rig, partial, end_frame=20)
    assert m.meta["ignored_bvh"] == ["LThumb", "RThumb"]
    assert caplog.text.count("BVH joints ignored (no rig joint): LThumb, RThumb") == 1


def test_jump_range_leaves_and_meets_the_ground(anny_rig, shared_data):
    """configs/jump_cmu.yaml's range: three jumps, both feet off the ground (lowest foot joint above 6 cm) and back."""
    m = bvh_motion(shared_data / "bvh" / "01_01_forward_jumps.bvh", anny_rig, fps=30, start_frame=161, end_frame=721)
    assert len(m.times) == 140  # file frames 161..720 at 120 fps -> 4.67 s at 30 fps
    h = posed_heads(anny_rig.heads, m.transforms)
    lowest = h[:, [anny_rig.index(n) for n in FEET], 1].min(axis=1)
    air = lowest > 0.06
    takeoffs = np.flatnonzero(air[1:] & ~air[:-1]) + 1
    landings = np.flatnonzero(~air[1:] & air[:-1]) + 1
    assert len(takeoffs) == 3 and len(landings) == 3 and np.all(landings > takeoffs), (takeoffs, landings)
    assert 0.15 < lowest.max() < 0.25 and lowest.min() > -0.03
    assert h[-1, 0, 2] - h[0, 0, 2] > 1.5, "jumps forward along +z"


# ------------------------------------------------------------------------------------------------
# Anny's walk cycle
# ------------------------------------------------------------------------------------------------


def test_anny_walk_cycle(anny_rig):
    from gaussians.motion.anny_walk import anny_walk_motion, load_walk_cycle

    cycle = load_walk_cycle()
    assert cycle.period_frames == 40 and cycle.rig == "default_no_toes"
    assert {"root", "left_foot_ik", "right_knee_ik", "left_hand_ik"} <= set(cycle.curves)
    m = anny_walk_motion(anny_rig, cycles=2)
    assert m.duration_s == pytest.approx(2 * 40 / 24) and m.end == "loop"
    assert bone_length_error(anny_rig, m.transforms) < 1e-5
    assert m.meta["ik_max_miss_m"] < 1e-3, "every foot and hand target reached"
    h = posed_heads(anny_rig.heads, m.transforms)
    root = h[:, 0]
    walked = root[-1, 2] - root[0, 2]
    assert 1.4 < walked < 1.8 and np.abs(root[:, 0]).max() < 0.05  # 0.785 m per cycle x leg scale
    assert np.linalg.norm(np.diff(root, axis=0), axis=1).max() < 0.05
    lowest = h[:, [anny_rig.index(n) for n in FEET], 1].min(axis=1)
    assert -0.02 < lowest.min() and lowest.max() < 0.05
    # The loop goes on walking, seamlessly.
    t = m.duration_s
    a, b = m.sample([t - 1e-3, t + 1e-3])
    assert np.abs(a - b).max() < 5e-3
    later = posed_heads(anny_rig.heads, m.sample([t + 0.5]))[0, 0]
    assert later[2] > root[-1, 2]
    fast = anny_walk_motion(anny_rig, speed=2.0, cycles=1, end="hold")
    assert fast.duration_s == pytest.approx(40 / 48) and fast.loop_offset is None
    with pytest.raises(ValueError, match="rig must be an Anny cmu_mb rig"):
        anny_walk_motion(chain_rig())
    with pytest.raises(ValueError, match="cycles must be an integer >= 1, got 0"):
        anny_walk_motion(anny_rig, cycles=0)
