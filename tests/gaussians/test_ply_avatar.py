"""PLY avatars with a skinned template, and interior filling from the Gaussians alone."""

from __future__ import annotations

import numpy as np
import pytest

import gaussians
from gaussians import ParticleKind
from gaussians.avatars.anny import cached_anny_avatar
from gaussians.core.geometry import mesh_volume
from gaussians.core.skinning import dense_weights
from gaussians.objects.primitives import make_sphere
from gaussians.particles.gaussian_fill import fill_from_gaussians
from gaussians.particles.mesh_query import MeshQuery


@pytest.fixture(scope="module")
def anny():
    return cached_anny_avatar()


def _template_of(av) -> gaussians.Template:
    return gaussians.Template(av.rig, av.mesh_vertices, av.mesh_faces, av.mesh_skin_indices, av.mesh_skin_weights)


def _rotation(axis, deg) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(deg)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


# ------------------------------------------------------------------------------ weight transfer
def test_weights_transferred_from_the_template_match_the_body_models_own(anny, tmp_path):
    """Anny's Gaussians lie on its mesh, so the nearest-point transfer must give back the weights
    Anny's sampling gave them (barycentric blend of the same triangle's vertex weights)."""
    gaussians.write_ply(tmp_path / "anny.ply", anny.cloud)
    gaussians.write_template(tmp_path / "template.npz", _template_of(anny))
    av = gaussians.build_ply_avatar(tmp_path / "anny.ply", tmp_path / "template.npz")
    j = len(anny.rig)
    ref = dense_weights(anny.skin_indices, anny.skin_weights, j)
    got = dense_weights(av.skin_indices, av.skin_weights, j)
    err = np.abs(got - ref).sum(axis=1)  # L1 per Gaussian, in [0, 2]
    assert np.median(err) < 1e-4
    assert np.mean(err < 0.05) > 0.99
    assert av.rig.joint_names == anny.rig.joint_names
    np.testing.assert_array_equal(av.cloud.means, anny.cloud.means)
    np.testing.assert_allclose(av.skin_weights.sum(axis=1), 1.0, atol=1e-5)


def test_an_avatar_folder_and_dense_weights_both_serve_as_templates(anny, tmp_path):
    gaussians.save_avatar(tmp_path / "saved", anny)
    from_folder = gaussians.read_template(tmp_path / "saved")
    np.testing.assert_array_equal(from_folder.vertices, anny.mesh_vertices)
    dense = dense_weights(anny.mesh_skin_indices, anny.mesh_skin_weights, len(anny.rig)).astype(np.float32)
    r = anny.rig
    np.savez(tmp_path / "dense.npz", format_version=np.int32(1), joint_names=np.array(r.joint_names), parents=r.parents,
             rest_transforms=r.rest_transforms, tails=r.tails, vertices=anny.mesh_vertices, faces=anny.mesh_faces,
             weights=dense)
    from_dense = gaussians.read_template(tmp_path / "dense.npz")
    np.testing.assert_allclose(dense_weights(from_dense.skin_indices, from_dense.skin_weights, len(r)),
                               dense_weights(anny.mesh_skin_indices, anny.mesh_skin_weights, len(r)), atol=1e-6)


def test_template_errors_name_the_file_and_key(anny, tmp_path):
    r = anny.rig
    np.savez(tmp_path / "nofaces.npz", format_version=np.int32(1), joint_names=np.array(r.joint_names), parents=r.parents,
             rest_transforms=r.rest_transforms, tails=r.tails, vertices=anny.mesh_vertices)
    with pytest.raises(ValueError, match=r"nofaces\.npz: key 'faces' must be present"):
        gaussians.read_template(tmp_path / "nofaces.npz")
    np.savez(tmp_path / "noweights.npz", format_version=np.int32(1), joint_names=np.array(r.joint_names),
             parents=r.parents, rest_transforms=r.rest_transforms, tails=r.tails, vertices=anny.mesh_vertices,
             faces=anny.mesh_faces)
    with pytest.raises(ValueError, match=r"noweights\.npz: per-vertex weights must be given"):
        gaussians.read_template(tmp_path / "noweights.npz")
    with pytest.raises(ValueError, match="template .*missing.npz must be a template .npz or an avatar folder"):
        gaussians.read_template(tmp_path / "missing.npz")


def test_transfer_follows_a_two_bone_template_across_the_joint():
    """A bar skinned to bone 0 below y = 0.5 and bone 1 above: points near each end take that bone."""
    import trimesh

    bar = trimesh.creation.box(extents=(0.1, 1.0, 0.1))
    bar = bar.subdivide().subdivide()
    v = np.asarray(bar.vertices, np.float32) + np.float32([0, 0.5, 0])
    w1 = np.clip((v[:, 1] - 0.4) / 0.2, 0, 1)
    idx = np.tile(np.int32([0, 1]), (len(v), 1))
    w = np.stack([1 - w1, w1], 1).astype(np.float32)
    rest = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
    rest[1, 1, 3] = 0.5
    rig = gaussians.Rig(["lower", "upper"], np.int32([-1, 0]), rest, np.float32([[0, 0.5, 0], [0, 1.0, 0]]))
    tpl = gaussians.Template(rig, v, np.asarray(bar.faces, np.int32), idx, w)
    pts = np.float32([[0.08, 0.1, 0.0], [0.0, 0.95, 0.09], [0.06, 0.5, 0.0]])
    ti, tw, dist = gaussians.transfer_weights(pts, tpl, k_weights=2)
    d = dense_weights(ti, tw, 2)
    np.testing.assert_allclose(d[0], [1, 0], atol=1e-6)
    np.testing.assert_allclose(d[1], [0, 1], atol=1e-6)
    np.testing.assert_allclose(d[2], [0.5, 0.5], atol=0.02)
    np.testing.assert_allclose(dist, [0.03, 0.04, 0.01], atol=1e-5)


def test_ply_transform_moves_means_covariances_and_is_undone_by_its_inverse(anny):
    cloud = anny.cloud.subset(np.arange(0, len(anny.cloud), 7))
    t = np.eye(4)
    t[:3, :3] = 1.7 * _rotation([0.3, 1.0, -0.2], 65.0)
    t[:3, 3] = [0.4, -1.0, 2.0]
    moved = gaussians.transform_cloud(cloud, t)
    np.testing.assert_allclose(moved.means, cloud.means @ t[:3, :3].T + t[:3, 3], atol=2e-5)
    a = t[:3, :3]
    np.testing.assert_allclose(moved.covariances(), np.einsum("ij,njk,lk->nil", a, cloud.covariances(), a), atol=1e-8)
    back = gaussians.transform_cloud(moved, np.linalg.inv(t))
    np.testing.assert_allclose(back.means, cloud.means, atol=2e-5)
    np.testing.assert_allclose(back.covariances(), cloud.covariances(), atol=1e-9)
    bad = np.diag([1.0, 2.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="uniform scale"):
        gaussians.transform_cloud(cloud, bad)
    with pytest.raises(ValueError, match="uniform scale"):
        gaussians.transform_cloud(cloud, np.diag([1.0, 1.0, -1.0, 1.0]))


# ------------------------------------------------------------------------------ filling from Gaussians
def test_a_shell_of_gaussians_fills_to_the_ball_it_encloses():
    c = np.array([0.1, 0.5, -0.2])
    for n, s in [(3000, 0.02), (20000, 0.01)]:
        cloud, *_ = make_sphere(0.2, c, num_surface_gaussians=n, fill_spacing_m=s)
        fill = fill_from_gaussians(cloud, s)
        exact = 4.0 / 3.0 * np.pi * 0.2**3
        assert abs(float(fill.volumes.sum()) / exact - 1.0) < 0.05
        r = np.linalg.norm(fill.interior - c, axis=1)
        assert r.max() < 0.2
        # every lattice cell deeper than two cells inside is filled
        lo = np.floor((c - 0.2) / s).astype(int)
        hi = np.floor((c + 0.2) / s).astype(int)
        cells = np.stack(np.meshgrid(*[np.arange(lo[d], hi[d] + 1) for d in range(3)], indexing="ij"), -1).reshape(-1, 3)
        deep = ((cells + 0.5) * s)[np.linalg.norm((cells + 0.5) * s - c, axis=1) < 0.2 - 2 * s]
        assert fill.contains(deep).all()


def test_a_shell_with_a_hole_still_fills_by_ray_parity_and_far_floaters_do_not_matter():
    c = np.zeros(3)
    cloud, *_ = make_sphere(0.2, c, num_surface_gaussians=6000, fill_spacing_m=0.02)
    keep = cloud.means[:, 1] < 0.17  # a cap of 7 cm radius cut off the top: the flood fill leaks in
    holed = cloud.subset(np.flatnonzero(keep))
    fill = fill_from_gaussians(holed, 0.02)
    exact = 4.0 / 3.0 * np.pi * 0.2**3
    assert fill.volumes.sum() > 0.8 * exact
    assert np.linalg.norm(fill.interior, axis=1).max() < 0.2 + 0.02
    # a few far floaters (2 m away) are taken as shell cells but must not flip anything inside
    floaters = gaussians.GaussianCloud.concatenate([holed, cloud.subset(np.arange(5))])
    floaters.means[-5:] += np.float32([2.0, 0.0, 0.0])
    fill2 = fill_from_gaussians(floaters, 0.02, max_ray_m=0.6)
    assert abs(len(fill2.interior) - len(fill.interior)) <= 0.02 * len(fill.interior)


def test_transparent_gaussians_do_not_form_the_shell():
    cloud, *_ = make_sphere(0.2, np.zeros(3), num_surface_gaussians=3000, fill_spacing_m=0.02)
    cloud.opacity_logits[:] = -6.0  # opacity 0.0025
    with pytest.raises(ValueError, match="opacity >= min_opacity"):
        fill_from_gaussians(cloud, 0.02)
    with pytest.raises(ValueError, match="spacing_m must give at most"):
        fill_from_gaussians(make_sphere(0.2, np.zeros(3), num_surface_gaussians=3000, fill_spacing_m=0.02)[0], 1e-4)


def test_filling_the_anny_avatar_from_its_gaussians_matches_its_mesh(anny):
    s = 0.0125
    fill = fill_from_gaussians(anny.cloud, s)
    vol = mesh_volume(anny.mesh_vertices, anny.mesh_faces)
    assert abs(float(fill.volumes.sum()) / vol - 1.0) < 0.05
    inside = MeshQuery(anny.mesh_vertices, anny.mesh_faces).inside(fill.interior, band=2.5 * s)
    assert inside.mean() > 0.97


def test_fill_avatar_without_a_mesh_gives_every_bone_its_particles(anny):
    mesh_fill = gaussians.fill_avatar(anny, 0.02)
    bare = gaussians.Avatar(anny.cloud, anny.rig, anny.skin_indices, anny.skin_weights, name="no-mesh")
    g = gaussians.fill_avatar(bare, 0.02, render_interior=True)
    kinds = np.bincount(g.kinds, minlength=3)
    assert kinds[ParticleKind.SURFACE] == len(anny.cloud)
    # fewer interior particles (cells holding Gaussians are not filled), about the same volume
    assert 0.6 < kinds[ParticleKind.INTERIOR] / np.sum(mesh_fill.kinds == ParticleKind.INTERIOR) < 1.1
    assert abs(float(g.volumes.sum()) / float(mesh_fill.volumes.sum()) - 1.0) < 0.06
    with_bones = set(mesh_fill.bone_ids[mesh_fill.kinds == ParticleKind.BONE])
    counts = np.bincount(g.bone_ids[g.kinds == ParticleKind.BONE], minlength=len(anny.rig))
    assert all(counts[j] >= 10 for j in with_bones)
    np.testing.assert_array_equal(g.visible, g.kinds != ParticleKind.BONE)
    np.testing.assert_array_equal(mesh_fill.visible, mesh_fill.kinds == ParticleKind.SURFACE)
    with pytest.raises(ValueError, match="must have a body mesh to be filled from it"):
        gaussians.fill_avatar(bare, 0.02, interior="mesh")


def test_real_trained_ply_fills_without_hanging(shared_data):
    cloud = gaussians.read_ply(shared_data / "ply" / "udon_sh3.ply")
    extent = float(np.ptp(cloud.means, axis=0).max())
    fill = fill_from_gaussians(cloud, extent / 40.0)
    assert fill.seconds < 10.0
    assert len(fill.interior) > 0 and np.all(np.isfinite(fill.volumes)) and np.all(fill.volumes > 0)
    lo, hi = cloud.means.min(axis=0), cloud.means.max(axis=0)
    assert np.all((fill.interior >= lo - extent / 40) & (fill.interior <= hi + extent / 40))


# ------------------------------------------------------------------------------ through the config
def test_a_ply_avatar_config_prepares_a_scene_with_its_interior_rendered(anny, tmp_path):
    from pipeline.config import config_from_dict
    from pipeline.scene_build import prepare_scene

    gaussians.write_ply(tmp_path / "anny.ply", anny.cloud)
    gaussians.write_template(tmp_path / "template.npz", _template_of(anny))
    cfg = config_from_dict({
        "avatar": {"type": "ply", "path": str(tmp_path / "anny.ply"), "template": str(tmp_path / "template.npz"),
                   "render_interior": True},
        "motion": {"type": "procedural", "name": "idle", "params": {"duration_s": 0.2}},
        "sim": {"frames": 2, "dx_m": 0.04}, "render": {"enabled": False}})
    scene = prepare_scene(cfg)
    assert len(scene.render_groups) == 2
    surface, inner = scene.render_groups
    assert len(surface.particle_index) == len(anny.cloud)
    assert len(inner.particle_index) > 1000
    np.testing.assert_allclose(inner.rest_covariances[:, 0, 0], (0.5 * 0.02) ** 2, rtol=1e-6)
    assert np.all((inner.opacities > 0) & (inner.opacities < 1))
    x0 = scene.particles.positions[scene.rigs[0].driven_particles[: len(anny.cloud)]]
    np.testing.assert_allclose(x0, anny.cloud.means, atol=1e-4)  # idle: the rest pose

    # no template (or "auto"): the template is fitted (tests/gaussians/test_template_fit.py); a missing file is an error
    assert config_from_dict({"avatar": {"type": "ply", "path": str(tmp_path / "anny.ply")}}).avatar.template is None
    assert config_from_dict({"avatar": {"type": "ply", "path": str(tmp_path / "anny.ply"), "template": "auto"}})
    with pytest.raises(Exception, match=r"avatar.template: .*nowhere.npz does not exist"):
        config_from_dict({"avatar": {"type": "ply", "path": str(tmp_path / "anny.ply"), "template": str(tmp_path / "nowhere.npz")}})
