"""The Anny avatar: orientation, size, rig, weights, Gaussians on the surface, skinning."""

from __future__ import annotations

import numpy as np
import pytest

from gaussians import lbs_numpy, load_avatar, save_avatar
from gaussians.core.geometry import mesh_volume

pytest.importorskip("anny")
pytest.importorskip("torch")


def test_world_orientation_and_size(avatar):
    v = avatar.mesh_vertices
    rig = avatar.rig
    assert abs(v[:, 1].min()) < 1e-6, "feet on the ground"
    height = v[:, 1].max()
    assert 1.5 < height < 2.0
    hips = rig.heads[rig.index("Hips")]
    assert abs(hips[0]) < 1e-6 and abs(hips[2]) < 1e-6 and 0.7 < hips[1] < 1.1
    head = rig.heads[rig.index("Head")]
    face = v[(v[:, 1] > head[1]) & (v[:, 1] < head[1] + 0.1)]
    assert face[:, 2].max() > head[2] + 0.06, "the nose points to +z"
    for side in ("Left", "Right"):
        ankle = rig.heads[rig.index(f"{side}Foot")]
        toe = rig.tails[rig.index(f"{side}ToeBase")]
        assert toe[2] > ankle[2] + 0.08, "toes point to +z"
    assert rig.heads[rig.index("LeftHand")][0] > 0.2 and rig.heads[rig.index("RightHand")][0] < -0.2, "left is +x"
    assert np.all(avatar.cloud.means[:, 1] > -1e-3)


def test_rig(avatar):
    rig = avatar.rig
    assert len(rig) == 31 and rig.joint_names[0] == "Hips"
    for name in ("LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LowerBack", "Spine", "Spine1",
                 "Neck", "Neck1", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "RightUpLeg"):
        assert name in rig.joint_names
    r = rig.rest_transforms[:, :3, :3].astype(np.float64)
    assert np.allclose(np.einsum("jab,jac->jbc", r, r), np.eye(3), atol=1e-5)
    assert np.allclose(np.linalg.det(r), 1.0, atol=1e-5)
    assert np.allclose(rig.rest_transforms[:, 3], [0, 0, 0, 1])
    # Children start at their parent's tail for the chains (legs, spine).
    for child, parent in (("LeftLeg", "LeftUpLeg"), ("Spine", "LowerBack"), ("RightForeArm", "RightArm")):
        assert np.allclose(rig.heads[rig.index(child)], rig.tails[rig.index(parent)], atol=1e-5)
    assert np.all(rig.parents[1:] < np.arange(1, len(rig)))


def test_skin_weights(avatar):
    n = len(avatar.cloud)
    assert n == 15000
    for idx, w in ((avatar.skin_indices, avatar.skin_weights), (avatar.mesh_skin_indices, avatar.mesh_skin_weights)):
        assert idx.shape[1] == 4 and idx.dtype == np.int32 and w.dtype == np.float32
        assert np.allclose(w.sum(1), 1.0, atol=1e-6)
        assert np.all(w >= 0) and idx.min() >= 0 and idx.max() < len(avatar.rig)
    # Gaussians on the left shin are mostly driven by LeftLeg.
    rig = avatar.rig
    knee, ankle = rig.heads[rig.index("LeftLeg")], rig.heads[rig.index("LeftFoot")]
    mid = 0.5 * (knee + ankle)
    near = np.linalg.norm(avatar.cloud.means - mid, axis=1) < 0.07
    assert near.sum() > 20
    assert np.mean(avatar.skin_indices[near, 0] == rig.index("LeftLeg")) > 0.9


def test_gaussians_on_surface_and_flat(avatar):
    from gaussians.particles.mesh_query import MeshQuery

    cloud = avatar.cloud
    q = MeshQuery(avatar.mesh_vertices, avatar.mesh_faces)
    d = q.unsigned_distance(cloud.means, max_dist=0.1)
    assert d.max() < 1e-4
    sc = cloud.scales
    spacing = np.median(sc[:, 0]) / 0.6
    assert 0.006 < spacing < 0.02
    assert np.allclose(sc[:, 0], sc[:, 1]) and np.allclose(sc[:, 2], 0.15 * sc[:, 0], rtol=1e-4)
    # Normal axis points outward: a step along it leaves the body.
    normals = cloud.rotations[:, :, 2]
    out = q.winding_inside(cloud.means + 0.002 * normals)
    inn = q.winding_inside(cloud.means - 0.002 * normals)
    assert out.mean() < 0.05 and inn.mean() > 0.9
    assert np.allclose(np.linalg.norm(cloud.quats, axis=1), 1, atol=1e-5)
    assert np.all(np.abs(cloud.opacities - 0.95) < 1e-4)
    assert cloud.sh_degree == 0
    rgb = cloud.base_colors()
    assert rgb.min() >= 0 and rgb.max() <= 1 and len(np.unique(np.round(rgb, 2), axis=0)) > 50


def test_identity_pose_lbs_returns_rest(avatar):
    s = np.tile(np.eye(4, dtype=np.float32), (len(avatar.rig), 1, 1))
    assert np.allclose(lbs_numpy(avatar.cloud.means, avatar.skin_indices, avatar.skin_weights, s), avatar.cloud.means, atol=1e-6)
    assert np.allclose(lbs_numpy(avatar.mesh_vertices, avatar.mesh_skin_indices, avatar.mesh_skin_weights, s), avatar.mesh_vertices, atol=1e-6)


def test_lbs_matches_anny_posed_mesh(avatar):
    """Our frame conversion + skinning reproduce Anny's own posed vertices."""
    import torch

    from gaussians.avatars.anny import ANNY_TO_WORLD, _anny_model

    model = _anny_model("cmu_mb")
    nb = len(model.bone_labels)
    rng = np.random.default_rng(0)
    from gaussians.core.geometry import matrix_from_quat, quat_from_axis_angle

    rot = matrix_from_quat(quat_from_axis_angle(rng.normal(size=(nb, 3)), rng.uniform(0, 0.5, nb)))
    pose = torch.eye(4, dtype=model.dtype)[None, None].repeat(1, nb, 1, 1)
    pose[0, :, :3, :3] = torch.as_tensor(rot, dtype=model.dtype)
    with torch.no_grad():
        out = model(pose_parameters=pose)
    rest_a = out["rest_vertices"][0].double().numpy()
    offset = avatar.mesh_vertices[0].astype(np.float64) - ANNY_TO_WORLD @ rest_a[0]
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = ANNY_TO_WORLD, offset
    s = t @ out["bone_poses"][0].double().numpy() @ np.linalg.inv(out["rest_bone_poses"][0].double().numpy()) @ np.linalg.inv(t)
    ours = lbs_numpy(avatar.mesh_vertices, avatar.mesh_skin_indices, avatar.mesh_skin_weights, s)
    ref = out["vertices"][0].double().numpy() @ ANNY_TO_WORLD.T + offset
    err = np.linalg.norm(ours - ref, axis=1)
    assert np.median(err) < 1e-4 and np.percentile(err, 99) < 3e-3  # top-4 of Anny's 7 influences


def test_mesh_closed_with_positive_volume(avatar):
    vol = mesh_volume(avatar.mesh_vertices, avatar.mesh_faces)
    assert 0.03 < vol < 0.12  # m^3 (about 50 litres for the default phenotype)
    f = avatar.mesh_faces
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)


def test_save_load_roundtrip(avatar, tmp_path):
    back = load_avatar(save_avatar(tmp_path / "anny", avatar))
    assert back.cloud.means.tobytes() == avatar.cloud.means.tobytes()
    assert back.cloud.sh.tobytes() == avatar.cloud.sh.tobytes()
    assert back.rig.joint_names == avatar.rig.joint_names
    assert back.rig.rest_transforms.tobytes() == avatar.rig.rest_transforms.tobytes()
    assert back.mesh_faces.tobytes() == avatar.mesh_faces.tobytes()
    assert back.mesh_skin_weights.tobytes() == avatar.mesh_skin_weights.tobytes()


def test_phenotype_changes_the_body(avatar):
    from gaussians import build_anny_avatar

    heavy = build_anny_avatar(num_gaussians=2000, phenotype={"weight": 1.0})
    assert mesh_volume(heavy.mesh_vertices, heavy.mesh_faces) > 1.05 * mesh_volume(avatar.mesh_vertices, avatar.mesh_faces)
    assert len(heavy.cloud) == 2000
    with pytest.raises(ValueError, match="num_gaussians must be >= 100"):
        build_anny_avatar(num_gaussians=10)
