"""Capsules, rotated boxes, 3DGS PLY objects, SH rotation and their config / scene plumbing (CPU, small)."""

from __future__ import annotations

import numpy as np
import pytest

from gaussians import (
    GaussianCloud,
    euler_xyz_matrix,
    load_ply_object,
    make_box,
    make_capsule,
    ply_object_cloud,
    rotate_sh,
    write_ply,
)
from pipeline.cache import scene_cache_key
from pipeline.config import ConfigError, config_from_dict, load_config
from pipeline.scene_build import prepare_scene
from render.sh import eval_sh

UDON = "ply/udon_sh3.ply"


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _segment_distance(p, start, axis, length):
    t = np.clip((p - start) @ axis, 0.0, length)
    return np.linalg.norm(p - (start + t[:, None] * axis), axis=1)


def _random_dirs(n: int, seed: int) -> np.ndarray:
    return _unit(np.random.default_rng(seed).normal(size=(n, 3)))


def _small_cloud(n: int = 50, opacity_logit: float = 2.0) -> GaussianCloud:
    rng = np.random.default_rng(3)
    return GaussianCloud(rng.normal(size=(n, 3)).astype(np.float32), np.full((n, 3), -3.0, np.float32),
                         np.tile(np.float32([1, 0, 0, 0]), (n, 1)), np.full(n, opacity_logit, np.float32),
                         (0.2 * rng.normal(size=(n, 4, 3))).astype(np.float32))


# ------------------------------------------------------------------------------------- capsule


@pytest.mark.parametrize("radius, length, axis", [(0.08, 0.3, (0, 1, 0)), (0.06, 0.2, (1, 1, 0.3)), (0.1, 0.0, (0, 0, 1))])
def test_capsule_volume_matches_the_exact_volume(radius, length, axis):
    _, positions, volumes, is_surface = make_capsule(radius, length, (0.13, 0.31, -0.27), axis,
                                                     num_surface_gaussians=2000, fill_spacing_m=0.01)
    exact = np.pi * radius**2 * length + 4.0 / 3.0 * np.pi * radius**3
    assert abs(float(volumes.astype(np.float64).sum()) / exact - 1.0) < 0.03
    assert (~is_surface).sum() > 100 and np.all(volumes > 0)


def test_capsule_surface_gaussians_lie_on_the_surface_with_outward_normals():
    radius, length, center, axis = 0.07, 0.25, np.array([0.2, 0.5, -0.1]), _unit(np.array([1.0, 2.0, -0.5]))
    cloud, positions, volumes, is_surface = make_capsule(radius, length, center, axis, num_surface_gaussians=1500,
                                                         fill_spacing_m=0.012, pattern="stripe")
    n = len(cloud)
    assert abs(n - 1500) < 0.05 * 1500 and is_surface[:n].all() and not is_surface[n:].any()
    np.testing.assert_array_equal(positions[:n], cloud.means)
    start = center - 0.5 * length * axis
    means = cloud.means.astype(np.float64)
    np.testing.assert_allclose(_segment_distance(means, start, axis, length), radius, atol=1e-6)
    t = np.clip((means - start) @ axis, 0.0, length)
    outward = _unit(means - (start + t[:, None] * axis))
    normals = cloud.rotations[:, :, 2].astype(np.float64)  # the flat Gaussian's local z axis
    np.testing.assert_allclose(np.einsum("ij,ij->i", normals, outward), 1.0, atol=1e-5)
    interior = positions[n:].astype(np.float64)
    assert np.all(_segment_distance(interior, start, axis, length) < radius - 0.25 * 0.012 + 1e-6)
    colors = cloud.base_colors()
    assert 0 < np.all(np.isclose(colors, colors[0]), axis=1).sum() < n  # the stripe shows


def test_capsule_rejects_bad_arguments():
    with pytest.raises(ValueError, match="axis must be 3 finite values, not all zero"):
        make_capsule(0.1, 0.2, (0, 0, 0), axis=(0, 0, 0))
    with pytest.raises(ValueError, match="length_m must be >= 0"):
        make_capsule(0.1, -0.2, (0, 0, 0))
    with pytest.raises(ValueError, match="fill_spacing_m must be in"):
        make_capsule(0.1, 0.2, (0, 0, 0), fill_spacing_m=0.2)
    with pytest.raises(ValueError, match="pattern must be"):
        make_capsule(0.1, 0.2, (0, 0, 0), pattern="dots")


def test_rotated_box_keeps_its_volume_and_its_faces_turn():
    size, center, rot = np.array([0.2, 0.1, 0.3]), np.array([0.0, 0.5, 0.0]), (20.0, 30.0, 40.0)
    cloud, positions, volumes, _ = make_box(size, center, fill_spacing_m=0.01, rotation_deg=rot)
    assert abs(float(volumes.sum()) / np.prod(size) - 1.0) < 0.01
    local = (cloud.means.astype(np.float64) - center) @ euler_xyz_matrix(rot)  # rows: R^T (p - c)
    np.testing.assert_allclose(np.max(np.abs(local) / (0.5 * size), axis=1), 1.0, atol=1e-5)


def test_euler_xyz_matrix_turns_about_x_first_then_y_then_z():
    np.testing.assert_allclose(euler_xyz_matrix((0, 90, 0)) @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(euler_xyz_matrix((90, 90, 0)) @ [0, 1, 0], [1, 0, 0], atol=1e-12)  # y -x-> z -y-> x
    with pytest.raises(ValueError, match="rotation_deg must be 3 finite angles"):
        euler_xyz_matrix((1.0, 2.0))


# ---------------------------------------------------------------------------------- SH rotation


@pytest.mark.parametrize("k", [4, 9, 16])
def test_rotate_sh_colour_along_rotated_direction_is_the_original(k):
    rng = np.random.default_rng(k)
    sh = (0.3 * rng.normal(size=(400, k, 3))).astype(np.float32)
    dirs = _random_dirs(400, seed=k + 1)
    rotation = euler_xyz_matrix(rng.uniform(-180, 180, 3))
    rotated = rotate_sh(sh, rotation)
    assert rotated.shape == sh.shape and rotated.dtype == np.float32
    np.testing.assert_array_equal(rotated[:, 0], sh[:, 0])  # the DC colour does not turn
    np.testing.assert_allclose(eval_sh(rotated, dirs @ rotation.T), eval_sh(sh, dirs), atol=1e-5)
    assert np.abs(rotated - sh).max() > 0.05  # it did change the view-dependent bands


def test_rotate_sh_composes_and_checks_its_input():
    rng = np.random.default_rng(7)
    sh = (0.3 * rng.normal(size=(100, 16, 3))).astype(np.float64)
    r1, r2 = euler_xyz_matrix((10.0, -35.0, 70.0)), euler_xyz_matrix((-120.0, 15.0, 5.0))
    np.testing.assert_allclose(rotate_sh(rotate_sh(sh, r1), r2), rotate_sh(sh, r2 @ r1), atol=1e-10)
    np.testing.assert_allclose(rotate_sh(rotate_sh(sh, r1), r1.T), sh, atol=1e-10)
    np.testing.assert_allclose(rotate_sh(sh, np.eye(3)), sh, atol=1e-12)
    np.testing.assert_array_equal(rotate_sh(sh[:, :1], r1), sh[:, :1])
    with pytest.raises(ValueError, match="rotation must be a proper rotation"):
        rotate_sh(sh, np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="sh must have shape"):
        rotate_sh(sh[:, :5], r1)


# ----------------------------------------------------------------------------------- PLY objects


def test_udon_ply_loads_as_a_filled_object(shared_data):
    from gaussians import read_ply

    raw = read_ply(shared_data / UDON)
    center = np.array([0.3, 0.2, -0.1])
    cloud, positions, volumes, is_surface = load_ply_object(shared_data / UDON, center, scale=0.1,
                                                            fill_spacing_m=0.0125, up_axis="-y")
    kept = int((raw.opacities >= 0.05).sum())
    assert len(cloud) == kept < len(raw) and cloud.sh.shape[1] == 16
    assert is_surface.sum() == kept and is_surface[:kept].all()
    np.testing.assert_array_equal(positions[:kept], cloud.means)
    assert (~is_surface).sum() > 20 and np.all(volumes > 0) and len(volumes) == len(positions)
    box_centre = 0.5 * (cloud.means.min(0).astype(np.float64) + cloud.means.max(0))
    np.testing.assert_allclose(box_centre, center, atol=1e-6)
    np.testing.assert_allclose(cloud.log_scales, raw.log_scales[raw.opacities >= 0.05] + np.log(0.1), atol=1e-5)


def test_udon_scaled_by_two_has_eight_times_the_volume(shared_data):
    # The same object at twice the size, filled at twice the spacing (the same lattice in object
    # units, as the lattice is world-aligned and the centre is at the origin): volume x 8.
    a = load_ply_object(shared_data / UDON, (0, 0, 0), scale=0.1, fill_spacing_m=0.0125, up_axis="-y")
    b = load_ply_object(shared_data / UDON, (0, 0, 0), scale=0.2, fill_spacing_m=0.025, up_axis="-y")
    ratio = float(b[2].astype(np.float64).sum() / a[2].astype(np.float64).sum())
    assert abs(ratio / 8.0 - 1.0) < 0.10, ratio
    np.testing.assert_allclose(b[0].means, 2.0 * a[0].means, atol=1e-5)
    np.testing.assert_allclose(b[0].log_scales - a[0].log_scales, np.log(2.0), atol=1e-5)


def test_udon_rotation_turns_means_covariances_and_colours_and_keeps_the_volume(shared_data):
    path = shared_data / UDON
    base = load_ply_object(path, (0, 0, 0), scale=0.1, fill_spacing_m=0.0125, up_axis="-y")
    quarter = load_ply_object(path, (0, 0, 0), scale=0.1, fill_spacing_m=0.0125, up_axis="-y", rotation_deg=(0, 90, 0))
    np.testing.assert_allclose(quarter[0].means, base[0].means @ euler_xyz_matrix((0, 90, 0)).T, atol=1e-6)
    assert abs(float(quarter[2].sum() / base[2].sum()) - 1.0) < 1e-5  # a quarter-turn maps lattice cells onto cells

    rot = (30.0, 45.0, 10.0)
    turned = load_ply_object(path, (0, 0, 0), scale=0.1, fill_spacing_m=0.0125, up_axis="-y", rotation_deg=rot)
    r = euler_xyz_matrix(rot)
    m0, m1 = base[0].means.astype(np.float64), turned[0].means.astype(np.float64)
    np.testing.assert_allclose(m1 - m1.mean(0), (m0 - m0.mean(0)) @ r.T, atol=1e-5)
    np.testing.assert_allclose(turned[0].covariances(), np.einsum("ij,njk,lk->nil", r, base[0].covariances(), r),
                               atol=1e-6)
    dirs = _random_dirs(len(m0), seed=5)
    np.testing.assert_allclose(eval_sh(turned[0].sh, dirs @ r.T), eval_sh(base[0].sh, dirs), atol=1e-5)
    assert abs(float(turned[2].sum() / base[2].sum()) - 1.0) < 0.15  # other lattice alignment, same shape


def test_up_axis_is_a_rotation_and_ply_object_errors_name_the_argument(tmp_path):
    path = write_ply(tmp_path / "blob.ply", _small_cloud())
    flipped = ply_object_cloud(path, up_axis="-y")
    turned = ply_object_cloud(path, rotation_deg=(180, 0, 0))
    np.testing.assert_allclose(flipped.means, turned.means, atol=1e-6)
    np.testing.assert_allclose(flipped.sh, turned.sh, atol=1e-6)
    with pytest.raises(ValueError, match="path must be an existing Gaussian PLY file"):
        load_ply_object(tmp_path / "missing.ply", (0, 0, 0))
    with pytest.raises(ValueError, match="up_axis must be one of"):
        ply_object_cloud(path, up_axis="up")
    with pytest.raises(ValueError, match="scale must be > 0"):
        ply_object_cloud(path, scale=0.0)
    faint = write_ply(tmp_path / "faint.ply", _small_cloud(opacity_logit=-6.0))
    with pytest.raises(ValueError, match="min_opacity must leave some Gaussians"):
        ply_object_cloud(faint, min_opacity=0.05)


# -------------------------------------------------------------------------------- config, scene


def test_object_config_validation_names_the_key(tmp_path):
    def error(obj: dict) -> str:
        with pytest.raises(ConfigError) as e:
            config_from_dict({"objects": [obj]})
        return str(e.value)

    assert "objects[0].path: must be set for type 'ply'" in error({"type": "ply"})
    assert "objects[0].path: " + str(tmp_path / "no.ply") + " does not exist" in error({"type": "ply", "path": str(tmp_path / "no.ply")})
    (tmp_path / "a.txt").write_text("x")
    assert "objects[0].path: must be a .ply file" in error({"type": "ply", "path": str(tmp_path / "a.txt")})
    assert "objects[0].rotation_deg: must be (0, 0, 0) for type 'sphere'" in error({"rotation_deg": [0, 10, 0]})
    assert "objects[0].scale: must be > 0" in error({"type": "box", "scale": 0})
    assert "objects[0].axis: must be a non-zero direction" in error({"type": "capsule", "axis": [0, 0, 0]})
    assert "objects[0].length_m: must be >= 0" in error({"type": "capsule", "length_m": -1})
    assert "objects[0].min_opacity: must lie in [0, 1)" in error({"type": "box", "min_opacity": 1.0})
    assert "objects[0].type: must be one of" in error({"type": "cone"})


def test_relative_object_path_is_resolved_and_its_bytes_key_the_cache(tmp_path):
    write_ply(tmp_path / "blob.ply", _small_cloud())
    (tmp_path / "run.yaml").write_text("objects:\n  - {type: ply, path: blob.ply, position_m: [0, 0.5, 0]}\n")
    cfg = load_config(tmp_path / "run.yaml")
    assert cfg.objects[0].path == str((tmp_path / "blob.ply").resolve())
    key = scene_cache_key(cfg)
    write_ply(tmp_path / "blob.ply", _small_cloud(opacity_logit=1.0))
    assert scene_cache_key(cfg) != key


SMALL = {"avatar": {"num_gaussians": 2000}, "sim": {"dx_m": 0.04, "frames": 2, "device": "cpu"}}


def _object_rows(scene, index: int) -> slice:
    o = scene.objects[index]
    return slice(o.start, o.start + o.count)


def test_prepare_scene_capsule_and_box_masses_densities_and_ground_contact():
    cfg = config_from_dict({**SMALL, "objects": [
        {"type": "capsule", "radius_m": 0.06, "length_m": 0.12, "mass_kg": 0.7, "rotation_deg": [0, 0, 90],
         "velocity_mps": [0.0, 0.0, 1.5], "youngs_modulus_pa": 2.0e4, "poisson_ratio": 0.25},
        {"type": "box", "size_m": [0.1, 0.2, 0.12], "mass_kg": 1.2, "rotation_deg": [0, 30, 0],
         "position_m": [1.0, 0.3, 0.5]}]})
    scene = prepare_scene(cfg)
    p = scene.particles
    cap, box = _object_rows(scene, 0), _object_rows(scene, 1)
    capsule_volume = float(p.volumes[cap].astype(np.float64).sum())
    assert abs(capsule_volume / (np.pi * 0.06**2 * 0.12 + 4 / 3 * np.pi * 0.06**3) - 1.0) < 0.03
    assert abs(float((p.volumes[cap] * p.densities[cap]).sum()) - 0.7) < 1e-5
    np.testing.assert_allclose(p.densities[cap], 0.7 / capsule_volume, rtol=1e-5)
    assert abs(float((p.volumes[box] * p.densities[box]).sum()) - 1.2) < 1e-5
    np.testing.assert_allclose(p.velocities[cap], np.tile([0.0, 0.0, 1.5], (cap.stop - cap.start, 1)))
    assert np.all(p.youngs_modulus[cap] == 2.0e4) and np.allclose(p.poisson_ratio[cap], 0.25)
    lowest = float(p.positions[cap, 1].min())
    assert 0.0 <= lowest < 1e-4  # placed automatically: resting on the ground
    extent = p.positions[cap].max(0) - p.positions[cap].min(0)  # turned 90 deg about z: lies along x
    assert abs(extent[0] - (0.12 + 0.12)) < 1e-3 and abs(extent[1] - 0.12) < 1e-3  # (the caps' poles unsampled)
    np.testing.assert_allclose(0.5 * (p.positions[box].min(0) + p.positions[box].max(0)), [1.0, 0.3, 0.5], atol=0.01)


def test_prepare_scene_with_the_udon_ply_object(shared_data):
    cfg = config_from_dict({**SMALL, "sim": {**SMALL["sim"], "fill_spacing_m": 0.0125}, "objects": [
        {"type": "ply", "path": str(shared_data / UDON), "scale": 0.1, "up_axis": "-y", "mass_kg": 0.3,
         "rotation_deg": [0, 45, 0], "velocity_mps": [0.5, 0.0, 0.0]}]})
    scene = prepare_scene(cfg)
    p, rows = scene.particles, _object_rows(scene, 0)
    assert abs(float((p.volumes[rows] * p.densities[rows]).sum()) - 0.3) < 1e-5
    assert 0.0 <= float(p.positions[rows, 1].min()) < 1e-5  # placed on the ground
    group = scene.render_groups[-1]
    assert group.sh.shape[1] == 16 and group.rig == -1
    surface = len(group.particle_index)
    assert 2000 < surface < scene.objects[0].count  # its Gaussians plus interior particles
    np.testing.assert_array_equal(group.particle_index, np.arange(rows.start, rows.start + surface))
