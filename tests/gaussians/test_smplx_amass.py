"""SMPL-family avatars (``gaussians.avatars.smplx``) and AMASS motions (``gaussians.motion.amass``).

The licensed SMPL-X files are not needed: a synthetic body model in the SMPL ``.npz`` layout
(capsules per bone, joints regressed from marker vertices, two shape directions) and synthetic
AMASS clips stand in. The tests on the real ``smplx`` package / real model files skip with a reason.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from gaussians import SMPL_JOINT_NAMES, SMPLX_JOINT_NAMES, Rig, amass_motion, build_smplx_avatar, read_amass, read_body_model
from pipeline.config import ConfigError, config_from_dict, load_config
from pipeline.scene_build import prepare_scene

HAS_SMPLX = importlib.util.find_spec("smplx") is not None

SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
ORIGIN = np.array([0.01, 0.0, 0.02])  # model-frame pelvis, off the axis so the centring is tested
BODY = np.array([
    [0, 0, 0], [0.09, -0.08, 0], [-0.09, -0.08, 0], [0, 0.1, 0], [0.09, -0.45, 0], [-0.09, -0.45, 0],
    [0, 0.22, 0], [0.09, -0.83, 0], [-0.09, -0.83, 0], [0, 0.3, 0], [0.09, -0.88, 0.1], [-0.09, -0.88, 0.1],
    [0, 0.5, 0], [0.08, 0.42, 0], [-0.08, 0.42, 0], [0, 0.6, 0], [0.18, 0.44, 0], [-0.18, 0.44, 0],
    [0.45, 0.44, 0], [-0.45, 0.44, 0], [0.7, 0.44, 0], [-0.7, 0.44, 0],
], float)  # fmt: skip
# Capsules (from point, to point, radius) in model coordinates (before ORIGIN).
CAPSULES = [
    ((0, -0.06, 0), (0, 0.45, 0), 0.15),  # torso
    ((0, 0.5, 0), (0, 0.72, 0), 0.09),  # neck, head
] + [c for s in (1, -1) for c in (
    ((0.09 * s, -0.08, 0), (0.09 * s, -0.45, 0), 0.07),  # thigh
    ((0.09 * s, -0.45, 0), (0.09 * s, -0.83, 0), 0.05),  # shin
    ((0.09 * s, -0.83, 0), (0.09 * s, -0.88, 0.12), 0.045),  # foot
    ((0.08 * s, 0.42, 0), (0.45 * s, 0.44, 0), 0.05),  # shoulder, upper arm
    ((0.45 * s, 0.44, 0), (0.7 * s, 0.44, 0), 0.04),  # forearm
    ((0.7 * s, 0.44, 0), (0.86 * s, 0.44, 0), 0.035),  # hand
)]  # fmt: skip


def _capsule(a, b, r):
    import trimesh

    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    m = trimesh.creation.capsule(height=float(np.linalg.norm(d)), radius=r, count=[10, 10])
    m.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], d / np.linalg.norm(d)))
    m.apply_translation((a + b) / 2)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _smplx_parents() -> list[int]:
    parents = SMPL_PARENTS[:22] + [15, 15, 15]
    for wrist in (20, 21):
        for _ in range(5):  # index, middle, pinky, ring, thumb: three joints each
            first = len(parents)
            parents += [wrist, first, first + 1]
    return parents


def make_model(folder: Path, layout: str = "smpl") -> Path:
    """A synthetic body model ``.npz`` in the SMPL (24 joints) or SMPL-X (55 joints) layout."""
    if layout == "smpl":
        joints = np.concatenate([BODY, [[0.78, 0.44, 0], [-0.78, 0.44, 0]]])
        parents, name = SMPL_PARENTS, "SMPL_NEUTRAL.npz"
    else:
        parents, name = _smplx_parents(), "SMPLX_NEUTRAL.npz"
        head, fingers = [[0, 0.62, 0.05], [0.03, 0.66, 0.07], [-0.03, 0.66, 0.07]], []
        for s in (1, -1):
            fingers += [[s * (0.76 + 0.03 * k), 0.44, 0.01 * f - 0.02] for f in range(5) for k in range(3)]
        joints = np.concatenate([BODY, head, fingers])
    joints = joints + ORIGIN
    verts, faces, n = [], [], 0
    for a, b, r in CAPSULES:
        v, f = _capsule(np.add(a, ORIGIN), np.add(b, ORIGIN), r)
        verts.append(v)
        faces.append(f + n)
        n += len(v)
    verts.append(joints)  # marker vertices (in no triangle) that the regressor picks
    n_mesh = n
    v = np.concatenate(verts)
    if layout == "smplx":  # the smplx package picks landmark vertices up to index 9929
        v = np.concatenate([v, np.repeat(joints[:1], 10000 - len(v), 0)])
    j = len(joints)
    jreg = np.zeros((j, len(v)))
    jreg[np.arange(j), n_mesh + np.arange(j)] = 1.0
    d = np.linalg.norm(v[:, None] - joints[None], axis=-1)
    w = np.exp(-((d / 0.06) ** 2)) + 1e-12 * (d == d.min(axis=1, keepdims=True))
    w = w / w.sum(axis=1, keepdims=True)
    n_dirs = 2 if layout == "smpl" else 20
    dirs = np.zeros((len(v), 3, n_dirs))
    dirs[:, 1, 0] = 0.1 * (v[:, 1] - ORIGIN[1])  # taller
    dirs[:, 0, 1] = 0.1 * (v[:, 0] - ORIGIN[0])  # wider
    kintree = np.array([parents, np.arange(j)], np.int64)
    kintree[0, 0] = 2**32 - 1
    arrays = dict(v_template=v, shapedirs=dirs, J_regressor=jreg, weights=w, kintree_table=kintree.astype(np.uint32),
                  f=np.concatenate(faces).astype(np.uint32), posedirs=np.zeros((len(v), 3, 9 * (j - 1)), np.float32))
    if layout == "smplx":
        arrays.update(hands_componentsl=np.eye(45), hands_componentsr=np.eye(45), hands_meanl=np.zeros(45),
                      hands_meanr=np.zeros(45), lmk_faces_idx=np.zeros(51, np.int64), lmk_bary_coords=np.full((51, 3), 1 / 3))
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / name, **arrays)
    return folder / name


def model_joints(path: Path, betas=()) -> tuple[np.ndarray, np.ndarray]:
    """Rest vertices and joints of a model file straight from its arrays (model frame)."""
    data = np.load(path)
    v = data["v_template"] + (data["shapedirs"][..., : len(betas)] @ np.asarray(betas, float) if len(betas) else 0)
    return v, data["J_regressor"] @ v


def rz(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def make_clip(path: Path, num_joints: int = 55, frames: int = 121, fps: float = 120.0, yaw_deg: float = 30.0,
              speed: float = 1.0, right_hip: float = 0.0) -> dict:
    """A synthetic AMASS clip: a standing root turned by ``yaw_deg`` about AMASS's up axis, the left
    knee bending at a constant rate (1.2 rad/s about x), the left shoulder raising, ``trans`` linear
    (times ``speed``), the right hip flexed by a constant ``right_hip`` [rad]."""
    t = np.arange(frames) / fps
    poses = np.zeros((frames, num_joints, 3))
    root = rz(yaw_deg) @ Rotation.from_euler("x", 90, degrees=True).as_matrix()  # y-up model -> z-up world
    poses[:, 0] = Rotation.from_matrix(root).as_rotvec()
    poses[:, 4, 0] = 1.2 * t  # left_knee
    poses[:, 16, 2] = 0.5 * t  # left_shoulder
    poses[:, 2, 0] = -right_hip  # right_hip
    if num_joints == 55:
        poses[:, 25, 2] = 0.3  # left_index1: dropped on an SMPL rig
    trans = speed * np.stack([0.5 * t, -0.2 * t, 0.05 * t], axis=1) + [0.0, 0.0, 0.9]
    np.savez(path, poses=poses.reshape(frames, -1), trans=trans, mocap_framerate=np.array(fps),
             betas=np.zeros(16), gender=np.array("neutral"))
    return {"poses": poses, "trans": trans, "t": t}


def reference_fk(poses: np.ndarray, trans: np.ndarray, joints: np.ndarray, parents) -> tuple[np.ndarray, np.ndarray]:
    """SMPL's own kinematics (AMASS world): G_j = G_parent [R_j | J_j - J_parent]; returns the
    global rotations (T, J, 3, 3) and posed joints + trans (T, J, 3)."""
    t_count, j = poses.shape[0], len(parents)
    rot = Rotation.from_rotvec(poses[:, :j].reshape(-1, 3)).as_matrix().reshape(t_count, j, 3, 3)
    g_r = np.zeros((t_count, j, 3, 3))
    g_t = np.zeros((t_count, j, 3))
    for k, p in enumerate(parents):
        if p < 0:
            g_r[:, k], g_t[:, k] = rot[:, k], joints[k]
        else:
            g_r[:, k] = g_r[:, p] @ rot[:, k]
            g_t[:, k] = g_t[:, p] + np.einsum("tab,b->ta", g_r[:, p], joints[k] - joints[p])
    return g_r, g_t + trans[:, None]


def posed(rig: Rig, s: np.ndarray) -> np.ndarray:
    h = rig.heads.astype(np.float64)
    s = s.astype(np.float64)
    return np.einsum("tjab,jb->tja", s[..., :3, :3], h) + s[..., :3, 3]


C = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # AMASS z up -> our y up


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return make_model(tmp_path_factory.mktemp("smpl"))


@pytest.fixture(scope="module")
def avatar(model):
    return build_smplx_avatar(model, num_gaussians=600, backend="numpy")


# ------------------------------------------------------------------------------------------ avatar


def test_avatar_rig_mesh_and_weights(model, avatar):
    rig = avatar.rig
    assert rig.joint_names == SMPL_JOINT_NAMES and rig.parents.tolist() == SMPL_PARENTS
    mesh = avatar.mesh_vertices[avatar.mesh_faces.reshape(-1)]
    assert abs(float(mesh[:, 1].min())) < 1e-6  # feet on the ground
    np.testing.assert_allclose(rig.heads[0, [0, 2]], 0.0, atol=1e-6)  # pelvis above the origin
    np.testing.assert_allclose(rig.rest_transforms[:, :3, :3], np.tile(np.eye(3), (24, 1, 1)), atol=0)
    v, joints = model_joints(model)
    shift = rig.heads[0] - joints[0]
    np.testing.assert_allclose(rig.heads, joints + shift, atol=1e-6)
    np.testing.assert_allclose(avatar.mesh_vertices, v + shift, atol=1e-6)
    assert np.isclose(shift[1], 0.88 + 0.045, atol=1e-3)  # the lowest foot point was at y = -0.925
    # tails: the first child's head; leaves 5 cm on along the parent -> joint direction
    np.testing.assert_allclose(rig.tails[4], rig.heads[7], atol=1e-6)
    np.testing.assert_allclose(rig.tails[22], rig.heads[22] + [0.05, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(avatar.skin_weights.sum(1), 1.0, atol=1e-6)
    np.testing.assert_allclose(avatar.mesh_skin_weights.sum(1), 1.0, atol=1e-6)
    assert len(avatar.cloud) == 600 and avatar.skin_indices.shape == (600, 4)
    # a Gaussian on the left shin is skinned mostly to the left knee
    g = avatar.cloud.means
    shin = (g[:, 0] > 0.05) & (g[:, 1] > rig.heads[4, 1] - 0.15) & (g[:, 1] < rig.heads[4, 1] - 0.06)
    assert shin.sum() > 5 and np.all(avatar.skin_indices[shin, 0] == 4)
    rgb = avatar.cloud.base_colors()
    assert np.all(np.abs(rgb - [0.80, 0.62, 0.52]) < 0.03)


def test_betas_move_vertices_along_shapedirs(model, avatar):
    tall = build_smplx_avatar(model, betas=[1.0], num_gaussians=200, backend="numpy")
    wide = build_smplx_avatar(model, betas=[0.0, 1.0], num_gaussians=200, backend="numpy")
    h0 = np.ptp(avatar.mesh_vertices[:, 1])
    assert np.isclose(np.ptp(tall.mesh_vertices[:, 1]), 1.1 * h0, rtol=1e-5)  # dir 0: 10% taller
    assert np.isclose(np.ptp(tall.mesh_vertices[:, 0]), np.ptp(avatar.mesh_vertices[:, 0]), rtol=1e-5)
    assert np.isclose(np.ptp(wide.mesh_vertices[:, 0]), 1.1 * np.ptp(avatar.mesh_vertices[:, 0]), rtol=1e-5)
    v, joints = model_joints(model, [0.0, 1.0])
    np.testing.assert_allclose(wide.rig.heads - wide.rig.heads[0], joints - joints[0], atol=1e-6)
    with pytest.raises(ValueError, match="betas must have at most 2 values"):
        read_body_model(model, betas=[0.0, 0.0, 1.0], backend="numpy")


def test_model_path_errors(tmp_path, model):
    with pytest.raises(ValueError, match="does not exist"):
        build_smplx_avatar(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="looked for SMPLX_FEMALE.npz"):
        build_smplx_avatar(model.parent, gender="female")
    with pytest.raises(ValueError, match="gender must be one of"):
        read_body_model(model, gender="other")
    assert read_body_model(model.parent, backend="numpy").joints.shape == (24, 3)  # found in the folder
    bad = tmp_path / "SMPL_MALE.npz"
    np.savez(bad, v_template=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"missing \['shapedirs'"):
        read_body_model(bad, backend="numpy")


# ------------------------------------------------------------------------------------------ motion


@pytest.mark.parametrize("num_joints", [55, 52])
def test_amass_fk_matches_smpl_kinematics(tmp_path, model, avatar, num_joints):
    clip = make_clip(tmp_path / "clip.npz", num_joints=num_joints)
    motion = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=None, ground="none")
    assert len(motion.times) == 121 and np.isclose(motion.duration_s, 1.0)
    assert np.isclose(motion.meta["heading_deg"], 30.0)
    s = motion.transforms
    _, joints = model_joints(model)
    body = list(range(22))  # a 52-joint clip has no SMPL 'left_hand'/'right_hand'; the rig's stay at rest
    g_r, g_p = reference_fk(clip["poses"][:, body], clip["trans"], joints[body], SMPL_PARENTS[:22])
    m = Rotation.from_euler("y", -30, degrees=True).as_matrix() @ C  # z up -> y up, then facing +z
    ours = posed(avatar.rig, s)
    np.testing.assert_allclose(ours[:, body] - ours[:, :1], (g_p - g_p[:, :1]) @ m.T, atol=1e-5)
    np.testing.assert_allclose(s[:, body, :3, :3], np.einsum("ab,tjbc->tjac", m, g_r), atol=1e-5)
    # the root follows trans (y up) and starts at the rig's rest pelvis
    np.testing.assert_allclose(ours[:, 0] - ours[0, 0], (clip["trans"] - clip["trans"][0]) @ m.T, atol=1e-5)
    np.testing.assert_allclose(ours[0, 0], avatar.rig.heads[0], atol=1e-6)
    np.testing.assert_allclose(s[0, 0, :3, :3], np.eye(3), atol=1e-6)  # facing +z at frame 0
    # rigid, and the hands (not in a 52-joint clip, or at rest in this 55-joint one) follow the wrists
    np.testing.assert_allclose(s[:, 22], s[:, 20], atol=1e-6)


def test_amass_resampling_hold_and_ground(tmp_path, avatar):
    make_clip(tmp_path / "clip.npz")
    full = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=None, ground="none")
    m30 = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=30, ground="none")
    np.testing.assert_allclose(m30.times, np.arange(31) / 30)
    np.testing.assert_allclose(m30.transforms, full.transforms[::4], atol=1e-6)
    m50 = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=50, ground="none")  # between source frames
    assert len(m50.times) == 51
    rel = np.linalg.inv(m50.transforms[:, 1].astype(np.float64)) @ m50.transforms[:, 4]
    angle = Rotation.from_matrix(rel[:, :3, :3]).as_rotvec()
    np.testing.assert_allclose(angle, np.stack([1.2 * m50.times, 0 * m50.times, 0 * m50.times], 1), atol=1e-5)
    part = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=None, start_frame=60, end_frame=100, ground="none")
    assert len(part.times) == 40
    # hold: after the end the last pose stays
    np.testing.assert_array_equal(m30.sample([m30.duration_s + 2.0])[0], m30.transforms[-1])
    assert m30.driven(5.0)
    stop = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=30, end="stop")
    assert not stop.driven(stop.duration_s + 0.1)
    # contact: one vertical shift that puts the planted (right) foot joint at its rest height
    make_clip(tmp_path / "stand.npz", speed=0.0, right_hip=0.5)
    free = amass_motion(tmp_path / "stand.npz", avatar.rig, fps=30, ground="none")
    contact = amass_motion(tmp_path / "stand.npz", avatar.rig, fps=30)
    lift = contact.meta["ground_lift_m"]
    assert lift < -0.005  # the flexed right leg lifted the foot; the contact pass brings it down
    shifted = free.transforms.copy()
    shifted[:, :, 1, 3] += lift
    np.testing.assert_allclose(contact.transforms, shifted, atol=1e-6)
    np.testing.assert_allclose(posed(avatar.rig, contact.transforms)[:, 11, 1], avatar.rig.heads[11, 1], atol=1e-5)


def test_amass_yaw_keep_and_errors(tmp_path, avatar):
    make_clip(tmp_path / "clip.npz", yaw_deg=30.0)
    keep = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=None, heading="keep", yaw_deg=10.0, ground="none")
    np.testing.assert_allclose(keep.transforms[0, 0, :3, :3], Rotation.from_euler("y", 40, degrees=True).as_matrix(), atol=1e-6)
    clip = read_amass(tmp_path / "clip.npz")
    assert clip.poses.shape == (121, 55, 3) and clip.fps == 120.0 and clip.gender == "neutral" and len(clip.betas) == 16
    cmu = Rig(["Hips", "Spine"], np.array([-1, 0], np.int32), np.tile(np.eye(4, dtype=np.float32), (2, 1, 1)),
              np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match=r"missing \['pelvis', 'left_hip'"):
        amass_motion(tmp_path / "clip.npz", cmu, fps=30)
    np.savez(tmp_path / "bad.npz", poses=np.zeros((4, 70)), trans=np.zeros((4, 3)), mocap_frame_rate=60.0)
    with pytest.raises(ValueError, match=r"poses must have shape \(T, 66 \| 72 \| 156 \| 165\)"):
        amass_motion(tmp_path / "bad.npz", avatar.rig, fps=30)
    np.savez(tmp_path / "shape.npz", betas=np.zeros(16))
    with pytest.raises(ValueError, match="must hold 'poses' and 'trans'"):
        read_amass(tmp_path / "shape.npz")
    np.savez(tmp_path / "norate.npz", poses=np.zeros((4, 66)), trans=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="mocap_framerate"):
        read_amass(tmp_path / "norate.npz")
    with pytest.raises(ValueError, match="must select at least one"):
        amass_motion(tmp_path / "clip.npz", avatar.rig, fps=30, start_frame=500)
    with pytest.raises(ValueError, match="ground must be one of"):
        amass_motion(tmp_path / "clip.npz", avatar.rig, fps=30, ground="floor")


# ------------------------------------------------------------------------------------------ config


def test_config_keys_validation_and_relative_paths(tmp_path, model):
    make_clip(tmp_path / "clip.npz")
    (tmp_path / "models").mkdir()
    model_copy = tmp_path / "models" / "SMPL_NEUTRAL.npz"
    model_copy.write_bytes(model.read_bytes())
    cfg_path = tmp_path / "smplx.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "avatar": {"type": "smplx", "model_path": "models", "gender": "neutral", "betas": [0.5]},
        "motion": {"type": "amass", "path": "clip.npz", "params": {"ground": "none"}},
    }))  # fmt: skip
    cfg = load_config(cfg_path)
    assert cfg.avatar.model_path == str((tmp_path / "models").resolve()) and cfg.avatar.betas == [0.5]
    assert cfg.motion.path == str((tmp_path / "clip.npz").resolve())
    with pytest.raises(ConfigError, match="avatar.model_path: required for avatar.type 'smplx'"):
        config_from_dict({"avatar": {"type": "smplx"}})
    with pytest.raises(ConfigError, match="motion.path: required for motion.type 'amass'") as e:
        config_from_dict({"avatar": {"type": "smplx", "model_path": str(tmp_path / "none")}, "motion": {"type": "amass"}})
    assert "avatar.model_path: " in str(e.value) and "does not exist" in str(e.value)  # every error at once
    with pytest.raises(ConfigError, match="avatar.gender: must be one of 'neutral', 'male', 'female'"):
        config_from_dict({"avatar": {"type": "smplx", "model_path": str(model), "gender": "x"}})


def test_pipeline_prepares_an_smplx_amass_scene(tmp_path, model):
    make_clip(tmp_path / "clip.npz")
    cfg = config_from_dict({
        "avatar": {"type": "smplx", "model_path": str(model), "num_gaussians": 800},
        "motion": {"type": "amass", "path": str(tmp_path / "clip.npz"), "params": {"ground": "none"}},
        "objects": [], "sim": {"frames": 2, "dx_m": 0.04, "device": "cpu"}, "eval": {"frames": [2]},
        "render": {"width": 64, "height": 64},
    })  # fmt: skip
    scene = prepare_scene(cfg)
    assert scene.avatars[0].num_surface == 800 and scene.frames == 2
    targets = scene.rigs[0].targets
    assert targets.shape == (3, 24, 4, 4)
    avatar = build_smplx_avatar(model, num_gaussians=800)
    expected = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=30, ground="none").transforms[:3]
    lift = targets[0, 0, 1, 3] - expected[0, 0, 1, 3]  # prepare_scene may lift a first pose below the ground
    expected[:, :, 1, 3] += lift
    np.testing.assert_allclose(targets, expected, atol=1e-5)
    assert lift >= -1e-6
    x0 = scene.particles.positions[:800]
    np.testing.assert_allclose(x0, scene.target_positions(0, 0), atol=1e-5)
    assert scene.particles.positions[:, 1].min() > -1e-4


# ------------------------------------------------------------------------------- the smplx package


@pytest.mark.skipif(not HAS_SMPLX, reason="the optional smplx package is not installed (pip install 'piavatar[smplx]')")
def test_smplx_package_backend_matches_numpy_and_amass_fk(tmp_path):
    import smplx
    import torch

    path = make_model(tmp_path, layout="smplx")
    a = read_body_model(path, betas=[0.5, -0.3], backend="smplx")
    b = read_body_model(path, betas=[0.5, -0.3], backend="numpy")
    assert a.backend == "smplx" and a.joints.shape == (55, 3)
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-5)
    np.testing.assert_allclose(a.joints, b.joints, atol=1e-5)
    np.testing.assert_array_equal(a.parents, b.parents)
    avatar = build_smplx_avatar(path, num_gaussians=300)
    assert avatar.rig.joint_names == SMPLX_JOINT_NAMES
    _check_fk_against_smplx(smplx.SMPLX(str(path), ext="npz", use_pca=False, flat_hand_mean=True, batch_size=2), avatar, tmp_path, torch)


def _check_fk_against_smplx(model, avatar, tmp_path, torch):
    """Posed joints of smplx's forward (a model of batch size 2) vs ours (relative to the pelvis,
    AMASS world -> ours)."""
    rng = np.random.default_rng(0)
    poses = np.zeros((2, 55, 3))
    poses[:, 0] = Rotation.from_matrix(Rotation.from_euler("x", 90, degrees=True).as_matrix()).as_rotvec()
    poses[:, 1:22] = rng.normal(0.0, 0.3, (2, 21, 3))
    trans = np.array([[0.0, 0.0, 0.9], [0.1, 0.2, 0.95]])
    np.savez(tmp_path / "clip.npz", poses=poses.reshape(2, -1), trans=trans, mocap_framerate=30.0)
    s = amass_motion(tmp_path / "clip.npz", avatar.rig, fps=None, ground="none").transforms
    ours = posed(avatar.rig, s)
    t = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        out = model(global_orient=t(poses[:, 0]), body_pose=t(poses[:, 1:22].reshape(2, -1)), transl=t(trans))
    ref = out.joints[:, :22].double().numpy()
    np.testing.assert_allclose(ours[:, :22] - ours[:, :1], (ref - ref[:, :1]) @ C.T, atol=1e-4)


def _real_model_path() -> str | None:
    p = os.environ.get("SMPLX_MODEL_PATH")
    return p if p and Path(p).exists() else None


@pytest.mark.skipif(not HAS_SMPLX or _real_model_path() is None,
                    reason="needs the smplx package and SMPLX_MODEL_PATH pointing at licensed SMPL-X model files "
                           "(smpl-x.is.tue.mpg.de)")
def test_real_smplx_model(tmp_path):
    import smplx
    import torch

    path = _real_model_path()
    avatar = build_smplx_avatar(path, num_gaussians=3000)
    assert avatar.rig.joint_names == SMPLX_JOINT_NAMES
    mesh = avatar.mesh_vertices[avatar.mesh_faces.reshape(-1)]
    assert abs(float(mesh[:, 1].min())) < 1e-6 and 1.4 < float(mesh[:, 1].max()) < 2.1
    assert avatar.rig.heads[16, 0] > 0  # left shoulder at +x
    np.testing.assert_allclose(avatar.skin_weights.sum(1), 1.0, atol=1e-6)
    file = read_body_model(path, backend="smplx").source  # smplx.create infers the type from the file name
    model = smplx.create(file, model_type="smplx", gender="neutral", use_pca=False, flat_hand_mean=True,
                         batch_size=2)
    _check_fk_against_smplx(model, avatar, tmp_path, torch)
