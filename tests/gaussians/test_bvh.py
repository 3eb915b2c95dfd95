"""BVH parsing, Euler conventions, forward kinematics, scale, resampling (NumPy only)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from gaussians.core.geometry import quat_from_matrix
from gaussians.motion.bvh import (
    CMU_UNIT_M,
    BvhClip,
    bvh_forward_kinematics,
    clip_from_transforms,
    end_site_positions,
    estimate_scale,
    euler_from_matrices,
    euler_matrices,
    global_positions,
    local_rotations,
    read_bvh,
    resample,
    root_translation,
    scale_clip,
    skeleton_height,
    slice_frames,
    write_bvh,
)

# Three joints, channels in unusual orders (6 on the root, 2 on a middle joint), "JOINT x {" on
# one line, an End Site; written with CRLF line ends. Line numbers matter for the error tests.
TINY = """HIERARCHY
ROOT pelvis
{
  OFFSET 0 0 0
  CHANNELS 6 Yrotation Xposition Zrotation Zposition Xrotation Yposition
  JOINT thigh
  {
    OFFSET 1.0 -0.5 0.25
    CHANNELS 2 Zrotation Xrotation
    JOINT shin {
      OFFSET 0 0 1
      CHANNELS 3 Xrotation Zrotation Yrotation
      End Site
      {
        OFFSET 0 -2 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 1 0 2 0 3 0 0 0 0 0
90 1 0 2 0 3 90 90 0 0 0
"""


def write(tmp_path, text: str, name: str = "tiny.bvh", newline: str = "\r\n"):
    path = tmp_path / name
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def edit_line(text: str, lineno: int, new: str) -> str:
    lines = text.split("\n")
    lines[lineno - 1] = new
    return "\n".join(lines)


def test_tiny_file_parsed_exactly(tmp_path):
    clip = read_bvh(write(tmp_path, TINY))
    assert clip.joint_names == ["pelvis", "thigh", "shin"]
    assert clip.parents.tolist() == [-1, 0, 1] and clip.parents.dtype == np.int32
    assert np.array_equal(clip.offsets, [[0, 0, 0], [1.0, -0.5, 0.25], [0, 0, 1]])
    assert clip.channels == [
        ("Yrotation", "Xposition", "Zrotation", "Zposition", "Xrotation", "Yposition"),
        ("Zrotation", "Xrotation"),
        ("Xrotation", "Zrotation", "Yrotation"),
    ]
    assert clip.channel_start.tolist() == [0, 6, 8]
    assert list(clip.end_sites) == [2] and np.array_equal(clip.end_sites[2], [0, -2, 0])
    assert clip.frames.shape == (2, 11) and clip.frames.dtype == np.float64
    assert np.array_equal(clip.frames[1], [90, 1, 0, 2, 0, 3, 90, 90, 0, 0, 0])
    assert clip.frame_time_s == 0.04 and clip.fps == pytest.approx(25.0) and clip.duration_s == pytest.approx(0.04)
    assert np.array_equal(root_translation(clip), [[1, 3, 2], [1, 3, 2]])
    # LF and CR-only line ends give the same clip.
    for nl in ("\n", "\r"):
        other = read_bvh(write(tmp_path, TINY, f"tiny_{len(nl)}{ord(nl[0])}.bvh", newline=nl))
        assert other.joint_names == clip.joint_names and np.array_equal(other.frames, clip.frames)


def test_forward_kinematics_by_hand(tmp_path):
    """R = R_c1 R_c2 R_c3 in channel order; p_child = p_parent + G_parent offset."""
    clip = read_bvh(write(tmp_path, TINY))
    g, p = bvh_forward_kinematics(clip)
    ends = end_site_positions(clip)[2]
    assert np.allclose(p[0], [[1, 3, 2], [2, 2.5, 2.25], [2, 2.5, 3.25]])
    assert np.allclose(ends[0], [2, 0.5, 3.25])
    # Frame 1: root Ry(90); thigh Rz(90) Rx(90) (not Rx Rz, which would put the shin elsewhere).
    assert np.allclose(p[1], [[1, 3, 2], [1.25, 2.5, 1.0], [1.25, 2.5, 0.0]], atol=1e-12)
    assert np.allclose(ends[1], [-0.75, 2.5, 0.0], atol=1e-12)
    r = local_rotations(clip)
    assert np.allclose(r[1, 1], euler_matrices([90, 90], "ZX"))
    assert np.allclose(g[1, 2], euler_matrices([90, 90, 90], "YZX"))
    assert np.allclose(global_positions(clip), p)


@pytest.mark.parametrize(
    "lineno, new, message",
    [
        (1, "HIERARCHYY", "tiny.bvh:1: expected HIERARCHY"),
        (2, "ROOT", "tiny.bvh:2: expected 'ROOT name'"),
        (8, "    OFFSET 1.0 -0.5", "tiny.bvh:8: expected 3 numbers for the OFFSET of joint 'thigh'"),
        (8, "    OFFSET 1.0 -0.5 x", "tiny.bvh:8: expected 3 numbers for the OFFSET of joint 'thigh'"),
        (9, "    CHANNELS 3 Zrotation Xrotation", "tiny.bvh:9: expected 'CHANNELS n' followed by n channel names"),
        (9, "    CHANNELS 2 Zrotation Wrotation", "tiny.bvh:9: channel names must be among"),
        (9, "    CHANNELS 2 Zrotation Zrotation", "tiny.bvh:9: channel 'Zrotation' of joint 'thigh' must appear once"),
        (11, "      CHANNELS 3 Xrotation Zrotation Yrotation", "tiny.bvh:11: expected 'OFFSET x y z' for joint 'shin'"),
        (13, "      End Sight", "tiny.bvh:13: expected 'End Site'"),
        (17, "    JOIN knee", "tiny.bvh:17: expected JOINT, End Site or '}' in joint 'shin'"),
        (20, "MOTIONS", "tiny.bvh:20: expected MOTION"),
        (21, "Frames: two", "tiny.bvh:21: expected 'Frames: n'"),
        (22, "Frame Time: 0", "tiny.bvh:22: expected 'Frame Time: seconds' with a number > 0"),
        (23, "0 1 0 2 0 3 0 0 0 0 abc", "tiny.bvh:23: expected numbers in frame 0, got 'abc'"),
        (24, "90 1 0 2 0 3 90 90 0 0", "tiny.bvh:24: expected 11 channel values in frame 1, got 10"),
        (21, "Frames: 3", "tiny.bvh:24: expected 3 frame lines (Frames: 3), got 2"),
    ],
)
def test_errors_name_file_line_and_expectation(tmp_path, lineno, new, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        read_bvh(write(tmp_path, edit_line(TINY, lineno, new)))


def test_truncated_file_error(tmp_path):
    text = "\n".join(TINY.split("\n")[:15])
    with pytest.raises(ValueError, match=re.escape("tiny.bvh:15: expected '}' closing the End Site of 'shin', got the end of the file")):
        read_bvh(write(tmp_path, text))


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_round_trip(order):
    rng = np.random.default_rng(1)
    a = rng.uniform(-179, 179, (500, 3))
    a[:, 1] = rng.uniform(-89, 89, 500)
    r = euler_matrices(a, order)
    assert np.allclose(euler_from_matrices(r, order), a, atol=1e-9)
    # With a reference the nearest equivalent angles are returned (here 360 degrees away).
    assert np.allclose(euler_from_matrices(r, order, reference_deg=a + 360 + rng.normal(0, 3, a.shape)), a + 360, atol=1e-9)
    # Intrinsic composition: R = R_c1 R_c2 R_c3.
    manual = np.eye(3)
    for k, c in enumerate(order):
        manual = manual @ euler_matrices([[a[0, k]]], c)[0]
    assert np.allclose(r[0], manual)
    with pytest.raises(ValueError, match="order must name three distinct axes"):
        euler_from_matrices(r, "ZZY")


def synthetic(frames: np.ndarray, frame_time: float = 0.01) -> BvhClip:
    """One root joint with 6 channels (positions then ZYX rotations) and one child."""
    chans = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    return BvhClip(["root", "child"], np.int32([-1, 0]), np.array([[0, 0, 0], [0, 1.0, 0]]), [chans, ()], {1: np.array([0, 1.0, 0])}, frames, frame_time, "synthetic")


def test_resample_slerp_and_exact_frames():
    f = np.zeros((3, 6))
    f[1] = [1, 2, 3, 40, -70, 100]
    f[2] = [2, 2, 3, -30, 20, 10]
    clip = synthetic(f, 0.01)
    up = resample(clip, 200.0)  # twice the rate: old frames at even indices
    assert up.num_frames == 5 and up.frame_time_s == pytest.approx(0.005)
    assert np.array_equal(up.frames[[0, 2, 4]], f)
    q = quat_from_matrix(local_rotations(clip)[:, 0])
    qm = quat_from_matrix(local_rotations(up)[:, 0])
    for k in range(2):  # the midpoint is half way along the geodesic
        d = lambda a, b: 2 * np.arccos(min(1.0, abs(float(np.dot(a, b)))))  # noqa: E731
        assert d(q[k], qm[2 * k + 1]) == pytest.approx(0.5 * d(q[k], q[k + 1]), abs=1e-9)
        assert d(qm[2 * k + 1], q[k + 1]) == pytest.approx(0.5 * d(q[k], q[k + 1]), abs=1e-9)
    assert np.allclose(up.frames[1, :3], [0.5, 1, 1.5]) and np.allclose(up.frames[3, :3], [1.5, 2, 3])
    # Euler angles stay continuous with the neighbours (no 360-degree wraps).
    assert np.abs(np.diff(up.frames[:, 3:], axis=0)).max() < 180
    down = resample(clip, 50.0)  # 0, 0.02 s
    assert down.num_frames == 2 and np.array_equal(down.frames, f[[0, 2]])
    with pytest.raises(ValueError, match="fps must be a finite number > 0, got 0"):
        resample(clip, 0)


def test_scale_and_slice():
    f = np.zeros((4, 6))
    f[:, :3] = np.arange(12).reshape(4, 3)
    f[:, 3] = 30.0
    clip = synthetic(f)
    s = scale_clip(clip, 0.5)
    assert np.array_equal(s.offsets, clip.offsets * 0.5) and np.array_equal(s.end_sites[1], [0, 0.5, 0])
    assert np.array_equal(s.frames[:, :3], f[:, :3] * 0.5) and np.array_equal(s.frames[:, 3:], f[:, 3:])
    assert np.allclose(global_positions(s), global_positions(clip) * 0.5)
    part = slice_frames(clip, 1, 3)
    assert np.array_equal(part.frames, f[1:3])
    with pytest.raises(ValueError, match="must select at least one"):
        slice_frames(clip, 10)
    with pytest.raises(ValueError, match="scale must be a finite number > 0"):
        scale_clip(clip, -1)


# ------------------------------------------------------------------------------------------------
# The real CMU clips
# ------------------------------------------------------------------------------------------------

CMU_JOINTS = 31


@pytest.fixture(scope="module")
def clips(shared_data):
    return {name: read_bvh(shared_data / "bvh" / f"{name}.bvh") for name in ("02_01_walk", "01_01_forward_jumps")}


def test_real_clips_parse(clips):
    walk, jumps = clips["02_01_walk"], clips["01_01_forward_jumps"]
    assert walk.num_frames == 344 and jumps.num_frames == 2752
    for clip in (walk, jumps):
        assert clip.num_joints == CMU_JOINTS and clip.fps == pytest.approx(120.0, rel=1e-4)
        assert clip.joint_names[0] == "Hips" and "LeftHandIndex1" in clip.joint_names
        assert clip.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
        assert all(c == ("Zrotation", "Yrotation", "Xrotation") for c in clip.channels[1:])
        assert clip.num_channels == 6 + 3 * (CMU_JOINTS - 1) and len(clip.end_sites) == 7  # toes, head, index fingers, thumbs
    assert walk.joint_names == jumps.joint_names and np.array_equal(walk.parents, jumps.parents)
    # Frame 0 is the added T-pose (README: UpLeg Z = +-21 deg, Arm Z = +-8 deg).
    z = lambda clip, joint: clip.channel_values(clip.index(joint), "Zrotation")[0]  # noqa: E731
    assert (z(walk, "LeftUpLeg"), z(walk, "RightUpLeg")) == (-21.0, 21.0)
    assert (z(walk, "LeftArm"), z(walk, "RightArm")) == (-8.0, 8.0)
    p = global_positions(slice_frames(walk, 0, 1))[0]
    left, right = p[walk.index("LeftFoot")], p[walk.index("RightFoot")]
    assert abs(left[0] - p[0, 0] + (right[0] - p[0, 0])) < 0.2, "T-pose feet roughly symmetric about the hips"


def test_real_clip_scale_and_resampling(clips):
    walk = clips["02_01_walk"]
    assert 24 < skeleton_height(walk) < 28
    assert estimate_scale(walk) == pytest.approx(CMU_UNIT_M, rel=0.05)  # ~1 m hips (README: ~0.056 m/unit)
    hips_m = global_positions(slice_frames(walk, 0, 1))[0, 0, 1] * estimate_scale(walk)
    assert 0.85 < hips_m < 1.05
    body = slice_frames(walk, 1)
    r30 = resample(body, 30.0)
    assert r30.num_frames == int(np.floor(body.duration_s * 30 + 1e-6)) + 1 == 86
    # Every 4th original frame is (nearly: Frame Time .0083333 is not exactly 1/120) a new one.
    a = local_rotations(r30)
    b = local_rotations(slice_frames(body, 0, None))[::4][: len(a)]
    assert np.abs(a - b).max() < 2e-3
    assert np.abs(root_translation(r30) - root_translation(body)[::4][: len(a)]).max() < 2e-3


# ------------------------------------------------------------------------------------------------
# Writing: a clip and a skinned motion as BVH files
# ------------------------------------------------------------------------------------------------


def test_written_clips_read_back(tmp_path, clips):
    """The tiny file (unusual channel orders, an End Site) and a real CMU clip: written, read back equal."""
    tiny = read_bvh(write(tmp_path, TINY))
    for clip in (tiny, slice_frames(clips["02_01_walk"], 0, 40)):
        write_bvh(clip, tmp_path / "out.bvh")
        back = read_bvh(tmp_path / "out.bvh")
        assert back.joint_names == clip.joint_names and back.channels == clip.channels
        assert np.array_equal(back.parents, clip.parents) and back.end_sites.keys() == clip.end_sites.keys()
        np.testing.assert_allclose(back.offsets, clip.offsets, atol=1e-6)
        np.testing.assert_allclose(back.frames, clip.frames, atol=1e-6)
        assert back.frame_time_s == pytest.approx(clip.frame_time_s, abs=1e-8)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bvh", "tiny.bvh"]  # no temporary file left


def test_a_skinned_motion_as_a_bvh_clip_has_the_motion_s_joints(tmp_path):
    """Rest pose first (zero rotations), the root at offset 0 with its posed head as position channels;
    the written file's forward kinematics gives the motion's joint positions and rotations back, in file units."""
    from gaussians.core.geometry import matrix_from_quat, quat_from_axis_angle
    from gaussians.core.skinning import posed_heads
    from gaussians.motion.base import forward_kinematics

    heads = np.float32([[0, 1, 0], [0.2, 1, 0], [0.2, 0.6, 0.1], [-0.2, 1.0, 0]])
    tails = np.float32([[0, 1.2, 0], [0.2, 0.6, 0.1], [0.2, 0.2, 0.1], [-0.2, 0.5, 0]])
    parents = np.int32([-1, 0, 1, 0])
    rest = np.tile(np.eye(4, dtype=np.float32), (4, 1, 1))
    rest[:, :3, 3] = heads
    from gaussians.core.types import Rig

    rig = Rig(["root", "a", "b", "c"], parents, rest, tails)
    rng = np.random.default_rng(3)
    t = 50
    angles = np.cumsum(rng.normal(0.0, 0.15, (t, 4)), axis=0) + np.linspace(0.0, 4.0, t)[:, None]  # rad: past +-180 deg
    axes = rng.normal(size=(4, 3))
    rot = matrix_from_quat(quat_from_axis_angle(axes / np.linalg.norm(axes, axis=1, keepdims=True), angles))
    s = forward_kinematics(rig, rot, root_offset=np.cumsum(rng.normal(0.0, 0.02, (t, 3)), axis=0))
    clip = clip_from_transforms(rig.joint_names, parents, heads, s, fps=30, tails_m=tails, unit_m=0.01)
    write_bvh(clip, tmp_path / "m.bvh")
    back = read_bvh(tmp_path / "m.bvh")
    assert back.num_frames == t + 1 and back.fps == pytest.approx(30.0) and list(back.end_sites) == [2, 3]
    assert back.channels[0][:3] == ("Xposition", "Yposition", "Zposition") and np.array_equal(back.offsets[0], [0, 0, 0])
    assert np.abs(np.diff(back.frames[1:, 3:], axis=0)).max() < 120.0  # angles continuous: no 360-degree jumps
    g, p = bvh_forward_kinematics(back)
    np.testing.assert_allclose(p[0] * 0.01, heads, atol=1e-6)  # frame 0: the rest pose
    np.testing.assert_allclose(g[0], np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(p[1:] * 0.01, posed_heads(heads, s), atol=2e-5)
    np.testing.assert_allclose(g[1:], s[..., :3, :3], atol=2e-5)
