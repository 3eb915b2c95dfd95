"""OSSO-style bone meshes: reading (folder / glb scene), lattice filling, voxel downsampling, fill_avatar."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from gaussians import ParticleKind, bone_mesh_particles, fill_avatar, read_bone_meshes, voxel_downsample
from gaussians.core.geometry import mesh_volume
from sim.kinematics import kabsch_numpy

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("anny")
pytest.importorskip("warp")

SPACING = 0.005  # lattice of the mesh fill: ~1000-3000 particles per capsule
BONES = ["LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg", "LowerBack", "Spine1", "LeftArm", "LeftForeArm",
         "RightArm", "RightForeArm", "Head"]


def capsule_spec(rig, names, shrink=0.25, max_radius=0.02):
    """``{joint: (a, b, radius)}``: the middle of each bone, radius min(max_radius, 0.15 length)."""
    out = {}
    for name in names:
        j = rig.index(name)
        h, t = rig.heads[j].astype(np.float64), rig.tails[j].astype(np.float64)
        length = np.linalg.norm(t - h)
        out[j] = (h + shrink * (t - h), t - shrink * (t - h), min(max_radius, 0.15 * length))
    return out


def capsule_mesh(a, b, r):
    """A closed trimesh capsule around the segment a -> b (z axis of trimesh's capsule mapped onto it)."""
    axis = b - a
    length = np.linalg.norm(axis)
    mesh = trimesh.creation.capsule(height=length, radius=r, count=[32, 32])
    T = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / length)
    T[:3, 3] = 0.5 * (a + b)
    mesh.apply_transform(T)
    return mesh


def segment_distance(p, a, b):
    ab = b - a
    u = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + u[:, None] * ab), axis=1)


def write_folder(folder, spec, rig, names=None):
    folder.mkdir(parents=True, exist_ok=True)
    for j, (a, b, r) in spec.items():
        capsule_mesh(a, b, r).export(folder / f"{(names or {}).get(j, rig.joint_names[j])}.glb")
    return folder


def write_scene(path, spec, rig):
    scene = trimesh.Scene()
    for j, (a, b, r) in spec.items():
        mesh = capsule_mesh(np.zeros(3), b - a, r)  # placed by the node transform, not in the vertices
        T = np.eye(4)
        T[:3, 3] = a
        scene.add_geometry(mesh, node_name=rig.joint_names[j], geom_name=f"{rig.joint_names[j]}_geometry", transform=T)
    scene.export(path)
    return path


@pytest.fixture(scope="module")
def spec(avatar):
    s = capsule_spec(avatar.rig, BONES)
    # Precondition of the volume checks: no two capsules overlap.
    t = np.linspace(0, 1, 64)[:, None]
    for i, (a1, b1, r1) in s.items():
        for j, (a2, b2, r2) in s.items():
            if i < j:
                assert segment_distance(a1 + t * (b1 - a1), a2, b2).min() > r1 + r2
    return s


@pytest.fixture(scope="module")
def folder(tmp_path_factory, spec, avatar):
    return write_folder(tmp_path_factory.mktemp("bones") / "osso", spec, avatar.rig)


@pytest.fixture(scope="module")
def meshes(folder, avatar):
    return read_bone_meshes(folder, avatar.rig)


@pytest.fixture(scope="module")
def filled(meshes):
    return bone_mesh_particles(meshes, SPACING)


def test_folder_and_scene_layouts_read_the_same(tmp_path, avatar, spec, meshes):
    assert sorted(meshes) == sorted(spec)
    scene = read_bone_meshes(write_scene(tmp_path / "skeleton.glb", spec, avatar.rig), avatar.rig)
    assert sorted(scene) == sorted(meshes)
    for j, (v, f) in meshes.items():
        assert v.dtype == np.float32 and f.dtype == np.int32 and v.shape[1] == 3 and f.shape[1] == 3
        a, b, r = spec[j]
        assert mesh_volume(v, f) == pytest.approx(mesh_volume(*scene[j]), rel=1e-5)
        # Every vertex lies on its capsule (world coordinates in both layouts).
        np.testing.assert_allclose(segment_distance(v.astype(np.float64), a, b), r, atol=1e-5)
        np.testing.assert_allclose(segment_distance(scene[j][0].astype(np.float64), a, b), r, atol=1e-5)


def test_particles_inside_their_capsule_with_the_lattice_count(spec, meshes, filled):
    pos, ids = filled
    assert pos.dtype == np.float32 and ids.dtype == np.int32
    assert np.all(np.diff(ids) >= 0) and set(np.unique(ids)) == set(spec)
    frac = pos / SPACING - 0.5  # lattice cell centres
    assert np.allclose(frac, np.round(frac), atol=1e-3)
    errors = []
    for j, (a, b, r) in spec.items():
        p = pos[ids == j].astype(np.float64)
        assert np.all(segment_distance(p, a, b) < r)
        expected = mesh_volume(*meshes[j]) / SPACING**3
        errors.append(len(p) / expected - 1.0)
    assert np.max(np.abs(errors)) < 0.15, errors


def test_overlapping_parts_go_to_the_deeper_one(avatar):
    rig = avatar.rig
    j1, j2 = rig.index("LeftArm"), rig.index("LeftForeArm")
    elbow = rig.heads[j2].astype(np.float64)
    spec = {j1: (rig.heads[j1].astype(np.float64), elbow, 0.04), j2: (elbow, rig.tails[j2].astype(np.float64), 0.03)}
    meshes = {j: (np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32))
              for j, m in ((j, capsule_mesh(*s)) for j, s in spec.items())}
    pos, ids = bone_mesh_particles(meshes, 0.01)
    assert len(np.unique(pos, axis=0)) == len(pos)  # no point given to both
    depth = {j: r - segment_distance(pos.astype(np.float64), a, b) for j, (a, b, r) in spec.items()}
    own = np.where(ids == j1, depth[j1], depth[j2])
    other = np.where(ids == j1, depth[j2], depth[j1])
    shared = other > 0.002  # well inside both
    assert shared.sum() > 50
    assert np.all(own[shared] >= other[shared] - 1e-3)


def test_names_scale_transform_and_errors(tmp_path, avatar):
    rig = avatar.rig
    spec = capsule_spec(rig, ["LeftUpLeg", "RightUpLeg"])
    base = read_bone_meshes(write_folder(tmp_path / "m", spec, rig), rig)
    # Names through joint_map; centimetres with scale; a frame shifted by 1 m undone by transform.
    left, right = rig.index("LeftUpLeg"), rig.index("RightUpLeg")
    cm = {j: (100.0 * (a + [1.0, 0, 0]), 100.0 * (b + [1.0, 0, 0]), 100.0 * r) for j, (a, b, r) in spec.items()}
    write_folder(tmp_path / "cm", cm, rig, names={left: "femur_l", right: "femur_r"})
    T = np.eye(4)
    T[0, 3] = -1.0
    moved = read_bone_meshes(tmp_path / "cm", rig, joint_map={"femur_l": "LeftUpLeg", "femur_r": "RightUpLeg"},
                             scale=0.01, transform=T)
    for j in base:
        np.testing.assert_allclose(moved[j][0], base[j][0], atol=1e-5)
    # Geometry names are used when the node names are not joints.
    scene = trimesh.Scene()
    scene.add_geometry(capsule_mesh(*spec[left]), node_name="node0", geom_name="LeftUpLeg")
    scene.export(tmp_path / "geom.glb")
    assert sorted(read_bone_meshes(tmp_path / "geom.glb", rig)) == [left]
    capsule_mesh(*spec[left]).export(tmp_path / "cm" / "Tibia_left.obj")
    with pytest.raises(ValueError, match=r"names \['Tibia_left', 'femur_r'\] are not rig joints.*joints are \['Hips'"):
        read_bone_meshes(tmp_path / "cm", rig, joint_map={"femur_l": "LeftUpLeg"})
    with pytest.raises(ValueError, match="joint_map: targets \\['Femur'\\] are not rig joints"):
        read_bone_meshes(tmp_path / "m", rig, joint_map={"x": "Femur"})
    with pytest.raises(ValueError, match="does not exist"):
        read_bone_meshes(tmp_path / "missing", rig)
    with pytest.raises(ValueError, match="must be a .glb/.gltf scene"):
        read_bone_meshes(tmp_path / "cm" / "Tibia_left.obj", rig)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no mesh files"):
        read_bone_meshes(tmp_path / "empty", rig)
    with pytest.raises(ValueError, match="transform must be a finite 4x4 matrix"):
        read_bone_meshes(tmp_path / "m", rig, transform=np.eye(3))
    with pytest.raises(ValueError, match="scale must be a positive number"):
        read_bone_meshes(tmp_path / "m", rig, scale=0.0)


def test_thin_part_falls_back_to_surface_points(avatar, caplog):
    rig = avatar.rig
    j = rig.index("LeftForeArm")
    a, b = rig.heads[j].astype(np.float64), rig.tails[j].astype(np.float64)
    thin = capsule_mesh(a, b, 0.003)
    with caplog.at_level(logging.INFO, logger="gaussians.particles.bone_meshes"):
        pos, ids = bone_mesh_particles({j: (np.asarray(thin.vertices, np.float32), np.asarray(thin.faces, np.int32))}, 0.02)
    assert "thin or small" in caplog.text
    assert len(pos) >= 10 and np.all(ids == j)
    assert np.all(segment_distance(pos.astype(np.float64), a, b) <= 0.003 + 1e-6)
    sv = np.linalg.svd(pos - pos.mean(0), compute_uv=False)
    assert sv[1] > 1e-3 * sv[0]  # not collinear


def random_rotation(rng):
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_voxel_downsample_tenfold_keeps_bones_fittable(filled):
    pos, ids = filled
    keep = voxel_downsample(pos, ids, 10)
    assert keep.dtype == np.int64 and np.all(np.diff(keep) > 0)
    rng = np.random.default_rng(1)
    for j in np.unique(ids):
        n0, p = int(np.sum(ids == j)), pos[keep][ids[keep] == j].astype(np.float64)
        assert n0 >= 500
        assert 0.07 <= len(p) / n0 <= 0.15, (j, n0, len(p))
        # The kept points are spread over the bone: Kabsch of a rigid move recovers the rotation.
        R, t = random_rotation(rng), rng.normal(size=3)
        R_fit, t_fit = kabsch_numpy(p, p @ R.T + t)
        angle = np.arccos(np.clip((np.trace(R.T @ R_fit) - 1) / 2, -1, 1))
        assert angle < 1e-4 and np.allclose(t_fit, t, atol=1e-6)
    # Few points: all kept; a small bone keeps >= 10 non-collinear points; factor 1 keeps all.
    small = np.concatenate([pos[ids == ids[0]][:8], pos[ids == ids[-1]][:40]])
    small_ids = np.repeat([0, 1], [8, 40])
    k = voxel_downsample(small, small_ids, 10)
    assert np.sum(small_ids[k] == 0) == 8 and np.sum(small_ids[k] == 1) >= 10
    assert np.array_equal(voxel_downsample(pos, ids, 1), np.arange(len(pos)))
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="factor must be an integer >= 1"):
            voxel_downsample(pos, ids, bad)


def test_fill_avatar_with_meshes_and_downsampling(avatar, spec, meshes):
    from gaussians.particles.avatar_fill import _bone_particles
    from gaussians.particles.mesh_query import MeshQuery

    s, sb = 0.02, 0.01
    default = fill_avatar(avatar, s, bone_spacing_m=sb)
    explicit = fill_avatar(avatar, s, bone_spacing_m=sb, bone_meshes=None, bone_downsample=1)
    for k in ("positions", "volumes", "kinds", "bone_ids", "skin_indices", "skin_weights"):
        assert np.array_equal(getattr(default, k), getattr(explicit, k))
    # The default bone particles are the capsule stations, unchanged.
    cap_pos, cap_ids, _ = _bone_particles(MeshQuery(avatar.mesh_vertices, avatar.mesh_faces), avatar.rig, sb, 0.03, 0.015)
    is_bone = default.kinds == ParticleKind.BONE
    np.testing.assert_array_equal(default.positions[is_bone], cap_pos.astype(np.float32))
    np.testing.assert_array_equal(default.bone_ids[is_bone], cap_ids)

    with_meshes = fill_avatar(avatar, s, bone_spacing_m=sb, bone_meshes=meshes)
    n_body = int(np.sum(~is_bone))
    np.testing.assert_array_equal(with_meshes.positions[:n_body], default.positions[:n_body])  # surface + interior
    b = with_meshes.kinds == ParticleKind.BONE
    pos, bid = with_meshes.positions[b].astype(np.float64), with_meshes.bone_ids[b]
    assert np.all(np.diff(bid) >= 0)
    for j, (a, c, r) in spec.items():  # covered bones: only inside their mesh
        assert np.sum(bid == j) >= 10
        assert np.all(segment_distance(pos[bid == j], a, c) < r)
    others = ~np.isin(cap_ids, list(spec))  # uncovered bones keep their capsules
    np.testing.assert_array_equal(with_meshes.positions[b][~np.isin(bid, list(spec))], cap_pos[others].astype(np.float32))
    assert np.all(with_meshes.skin_weights[b][:, 0] == 1) and np.array_equal(with_meshes.skin_indices[b][:, 0], bid)

    thinned = fill_avatar(avatar, s, bone_spacing_m=sb, bone_meshes=meshes, bone_downsample=10)
    tb = thinned.bone_ids[thinned.kinds == ParticleKind.BONE]
    n_full, n_thin = np.bincount(bid, minlength=len(avatar.rig)), np.bincount(tb, minlength=len(avatar.rig))
    assert np.all(n_thin[n_full > 0] >= np.minimum(n_full[n_full > 0], 10))
    assert 0.07 <= n_thin.sum() / n_full.sum() <= 0.2
    assert thinned.volumes.sum() == pytest.approx(with_meshes.volumes.sum(), rel=0.01)
    with pytest.raises(ValueError, match="bone_downsample must be an integer >= 1"):
        fill_avatar(avatar, s, bone_downsample=0)
    with pytest.raises(ValueError, match="bone_meshes keys must be joint indices"):
        fill_avatar(avatar, s, bone_meshes={99: meshes[next(iter(meshes))]})


def test_config_paths_validation_and_cache_key(tmp_path, avatar):
    from pipeline.cache import scene_cache_key
    from pipeline.config import ConfigError, load_config

    rig = avatar.rig
    write_folder(tmp_path / "assets" / "osso", capsule_spec(rig, ["LeftUpLeg"]), rig)
    (tmp_path / "cfg.yaml").write_text("avatar:\n  bone_meshes: assets/osso\n  bone_downsample: 10\n")
    cfg = load_config(tmp_path / "cfg.yaml")
    assert cfg.avatar.bone_meshes == str((tmp_path / "assets" / "osso").resolve()) and cfg.avatar.bone_downsample == 10
    key = scene_cache_key(cfg)
    assert key != scene_cache_key(load_config(tmp_path / "cfg.yaml", overrides=["avatar.bone_meshes=null"]))
    write_folder(tmp_path / "assets" / "osso", capsule_spec(rig, ["LeftUpLeg"], max_radius=0.015), rig)
    assert scene_cache_key(load_config(tmp_path / "cfg.yaml")) != key  # the files' bytes are in the key
    with pytest.raises(ConfigError, match="avatar.bone_downsample: must be an integer >= 1, got 0"):
        load_config(tmp_path / "cfg.yaml", overrides=["avatar.bone_downsample=0"])
    with pytest.raises(ConfigError, match="avatar.bone_meshes: .*nowhere does not exist"):
        load_config(tmp_path / "cfg.yaml", overrides=["avatar.bone_meshes=nowhere"])


def test_prepare_scene_uses_the_bone_meshes(tmp_path, avatar):
    from pipeline.config import load_config
    from pipeline.scene_build import prepare_scene

    rig = avatar.rig
    spec = capsule_spec(rig, ["LeftUpLeg", "RightUpLeg"])
    write_scene(tmp_path / "skeleton.glb", spec, rig)
    small = ["avatar.num_gaussians=2000", "sim.dx_m=0.05", "sim.frames=2", "eval.frames=[2]"]
    plain = prepare_scene(load_config(overrides=small)).rigs[0]
    cfg = load_config(overrides=small + [f"avatar.bone_meshes={tmp_path / 'skeleton.glb'}", "avatar.bone_downsample=10"])
    rig0 = prepare_scene(cfg).rigs[0]
    joints = np.asarray(rig0.bone_joints)
    assert len(rig0.bone_particles) < 0.5 * len(plain.bone_particles)
    assert np.all(np.bincount(joints, minlength=len(rig))[np.unique(np.asarray(plain.bone_joints))] >= 10)
    pos = rig0.canonical[np.asarray(rig0.bone_particles)].astype(np.float64)
    for j, (a, b, r) in spec.items():
        assert np.all(segment_distance(pos[joints == j], a, b) < r)
