"""Geometry helpers, skinning reference, blue-noise sampling, the ball."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from gaussians import lbs_numpy, make_box, make_sphere
from gaussians.core.geometry import (
    frames_from_normals,
    matrix_from_quat,
    mesh_volume,
    quat_from_axis_angle,
    quat_from_matrix,
    quat_slerp,
    rot_about,
)
from gaussians.core.skinning import dense_weights, topk_weights
from gaussians.particles.sampling import sample_surface


def _random_rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return matrix_from_quat(q)


def test_import_is_light():
    import subprocess

    code = "import sys, gaussians; print(sorted(m for m in ('torch','anny','trimesh','plyfile','warp','scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_quaternion_matrix_roundtrip():
    r = _random_rotations(500)
    q = quat_from_matrix(r)
    assert np.all(q[:, 0] >= 0)
    assert np.allclose(np.linalg.norm(q, axis=1), 1)
    assert np.allclose(matrix_from_quat(q), r, atol=1e-12)
    # Near-180-degree rotations stay accurate (the w-based formula alone would not be).
    r180 = matrix_from_quat(quat_from_axis_angle(np.array([[0.3, -0.5, 0.8]]), np.array([np.pi - 1e-9])))
    assert np.allclose(matrix_from_quat(quat_from_matrix(r180)), r180, atol=1e-9)


def test_slerp_endpoints_and_midpoint():
    a = quat_from_axis_angle(np.array([0.0, 0, 1]), np.array(0.2))
    b = quat_from_axis_angle(np.array([0.0, 0, 1]), np.array(1.0))
    assert np.array_equal(quat_slerp(a, b, 0.0), a / np.linalg.norm(a))
    assert np.allclose(quat_slerp(a, b, 1.0), b)
    assert np.allclose(quat_slerp(a, b, 0.5), quat_from_axis_angle(np.array([0.0, 0, 1]), np.array(0.6)))
    assert np.allclose(quat_slerp(a, -b, 0.5), quat_from_axis_angle(np.array([0.0, 0, 1]), np.array(0.6)))  # shorter arc


def test_frames_from_normals_right_handed():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(300, 3))
    n[0] = [0, 0, 1]
    n[1] = [0, -1, 0]
    f = frames_from_normals(n)
    assert np.allclose(np.linalg.det(f), 1)
    assert np.allclose(f[:, :, 2], n / np.linalg.norm(n, axis=1, keepdims=True))
    assert np.allclose(np.einsum("nij,nik->njk", f, f), np.eye(3), atol=1e-12)


def test_rot_about_fixes_pivot():
    h = np.array([0.1, 0.9, -0.2])
    t = rot_about(h, _random_rotations(1)[0])
    assert np.allclose(t[:3, :3] @ h + t[:3, 3], h)


def test_lbs_reference():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    idx = rng.integers(0, 3, size=(50, 2)).astype(np.int32)
    w = rng.random((50, 2)).astype(np.float32)
    w /= w.sum(1, keepdims=True)
    s = np.tile(np.eye(4, dtype=np.float32), (3, 1, 1))
    assert np.allclose(lbs_numpy(pts, idx, w, s), pts, atol=1e-6)  # weights sum to 1 within float32
    s[:, :3, 3] = [0.0, 1.0, 0.0]  # every joint translated: everything translated
    assert np.allclose(lbs_numpy(pts, idx, w, s), pts + [0, 1, 0], atol=1e-6)
    s = np.tile(np.eye(4, dtype=np.float32), (3, 1, 1))
    s[1] = rot_about(np.zeros(3), _random_rotations(1)[0])
    one = np.ones((50, 1), np.float32)
    assert np.allclose(lbs_numpy(pts, np.ones((50, 1), np.int32), one, s), pts @ s[1, :3, :3].T, atol=1e-6)
    with pytest.raises(ValueError, match="s must have shape"):
        lbs_numpy(pts, idx, w, s[:, :3])


def test_topk_weights():
    dense = np.array([[0.1, 0.5, 0.0, 0.3, 0.1], [0, 0, 2.0, 0, 0]])
    idx, w = topk_weights(dense, 2)
    assert idx.dtype == np.int32 and w.dtype == np.float32
    assert idx.tolist() == [[1, 3], [2, idx[1, 1]]]
    assert np.allclose(w, [[0.625, 0.375], [1.0, 0.0]])
    assert np.allclose(w.sum(1), 1, atol=1e-7)
    assert np.allclose(dense_weights(np.array([[0, 0, 2]]), np.array([[0.2, 0.3, 0.5]]), 3), [[0.5, 0, 0.5]])
    with pytest.raises(ValueError, match="positive sum"):
        topk_weights(np.zeros((1, 3)), 2)


def _icosphere(subdiv=4):
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_blue_noise_sampling_on_sphere():
    from scipy.spatial import cKDTree

    v, f = _icosphere()
    n = 2000
    s = sample_surface(v, f, n, seed=1)
    assert s.points.shape == (n, 3)
    assert np.allclose(np.linalg.norm(s.points, axis=1), 1.0, atol=3e-3)  # on the (faceted) sphere
    assert np.allclose(np.sum(s.barycentrics, 1), 1) and np.all(s.barycentrics >= 0)
    assert np.allclose(s.points, np.einsum("nk,nkd->nd", s.barycentrics, v[f[s.face_ids]]), atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", s.normals, s.points) > 0.99)  # outward
    nn = cKDTree(s.points).query(s.points, k=2)[0][:, 1]
    rnd = np.random.default_rng(0).normal(size=(n, 3))
    rnd /= np.linalg.norm(rnd, axis=1, keepdims=True)
    nn_rnd = cKDTree(rnd).query(rnd, k=2)[0][:, 1]
    # Evenly spread: far fewer close pairs and a much tighter spacing distribution than random.
    assert nn.min() > 0.25 * np.median(nn) and np.percentile(nn, 1) > 0.45 * np.median(nn)
    assert nn.std() / nn.mean() < 0.5 * nn_rnd.std() / nn_rnd.mean()
    expected = np.sqrt(4 * np.pi / n) * 1.075  # hexagonal spacing
    assert abs(np.median(s.spacing) / expected - 1) < 0.1
    assert np.array_equal(sample_surface(v, f, n, seed=1).points, s.points)  # deterministic


def test_sampling_respects_face_mask():
    v, f = _icosphere(3)
    top = v[f].mean(1)[:, 1] > 0
    s = sample_surface(v, f, 300, face_mask=top)
    assert np.all(top[s.face_ids])
    with pytest.raises(ValueError, match="num_samples must be >= 1"):
        sample_surface(v, f, 0)


def test_make_sphere():
    r, c = 0.11, np.array([0.0, 0.11, 0.45])
    cloud, pos, vol, surf = make_sphere(r, c, (0.9, 0.1, 0.1), num_surface_gaussians=1500, fill_spacing_m=0.012)
    assert len(cloud) == 1500 and surf.sum() == 1500 and np.all(surf[:1500]) and not surf[1500:].any()
    assert pos.dtype == np.float32 and vol.dtype == np.float32 and pos.shape == (len(vol), 3)
    assert np.array_equal(pos[:1500], cloud.means)
    d = np.linalg.norm(pos - c, axis=1)
    assert np.allclose(d[:1500], r, atol=1e-6)
    assert np.all(d[1500:] < r)
    assert abs(vol.sum() / (4 / 3 * np.pi * r**3) - 1) < 0.03
    assert np.all(vol > 0)
    normals = cloud.rotations[:, :, 2]
    assert np.all(np.einsum("ij,ij->i", normals, (pos[:1500] - c) / r) > 0.999)
    sc = cloud.scales
    assert np.allclose(sc[:, 0], sc[:, 1]) and np.all(sc[:, 2] < 0.25 * sc[:, 0])
    colors = np.unique(np.round(cloud.base_colors(), 3), axis=0)
    assert len(colors) == 2  # two-tone pattern
    assert np.all(cloud.opacities > 0.9)
    with pytest.raises(ValueError, match="radius_m must be > 0"):
        make_sphere(-1.0, c)
    with pytest.raises(ValueError, match="pattern must be"):
        make_sphere(r, c, pattern="plaid")


def test_mesh_volume_divergence_theorem():
    v, f = _icosphere(5)
    assert abs(mesh_volume(v, f) / (4 / 3 * np.pi) - 1) < 0.01
    assert mesh_volume(v, f[:, ::-1]) < 0


def test_make_box():
    size, c = np.array([0.3, 0.2, 0.25]), np.array([0.5, 0.1, -0.2])
    cloud, pos, vol, surf = make_box(size, c, num_surface_gaussians=2000, fill_spacing_m=0.02)
    n = int(surf.sum())
    assert 1500 < n < 2500 and len(cloud) == n and np.all(surf[:n]) and np.array_equal(pos[:n], cloud.means)
    rel = np.abs(pos - c) / (size / 2)
    assert np.allclose(rel[:n].max(axis=1), 1.0, atol=1e-5)  # on a face
    assert np.all(rel[n:].max(axis=1) < 1.0)
    assert abs(vol.sum() / np.prod(size) - 1) < 0.03 and np.all(vol > 0)
    normals = cloud.rotations[:, :, 2]
    outward = np.sign(pos[:n] - c) * (rel[:n] > 1 - 1e-5)
    assert np.allclose(normals, outward, atol=1e-5)
    with pytest.raises(ValueError, match="size_m must be positive edge lengths"):
        make_box([0.1, -1, 0.1], c)
