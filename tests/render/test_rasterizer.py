"""Tests of render/: camera, Warp rasterizer vs. NumPy reference, SH colours, video."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from render import (
    Camera,
    VideoWriter,
    colors_from_sh,
    eval_sh,
    frame_points,
    rasterize,
    rasterize_reference,
    read_video_frame_count,
    to_uint8,
    write_video,
)
from render.reference import project_covariances
from render.sh import SH_C0, SH_C1
from render.video import probe_video

DEVICE = "cpu"
_rasterize_module = sys.modules["render.rasterize"]  # the package attribute is the function


def _random_rotations(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


def _random_scene(rng, n, spread=0.6, scale=(0.01, 0.12)):
    means = rng.uniform(-spread, spread, (n, 3))
    rot = _random_rotations(rng, n)
    s = rng.uniform(*scale, (n, 3))
    covariances = np.einsum("nij,nj,nkj->nik", rot, s**2, rot)
    colors = rng.uniform(0.0, 1.0, (n, 3))
    opacities = rng.uniform(0.2, 1.0, n)
    return tuple(a.astype(np.float32) for a in (means, covariances, colors, opacities))


def _psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)


def _isotropic(sigma):
    return (np.eye(3, dtype=np.float32) * sigma**2)[None]


# ----------------------------------------------------------------------------------------------- camera


def test_look_at_projects_target_to_centre_and_keeps_up_up():
    cam = Camera.look_at((1.0, 2.0, 3.0), (0.0, 1.0, 0.0), fov_deg=50.0, width=80, height=60)
    uv, z = cam.project(np.array([[0.0, 1.0, 0.0], [0.0, 1.2, 0.0]]))
    np.testing.assert_allclose(uv[0], [40.0, 30.0], atol=1e-4)
    np.testing.assert_allclose(z[0], math.sqrt(1 + 1 + 9), rtol=1e-6)
    assert uv[1, 1] < 30.0  # world up is screen up (image y grows downwards)
    np.testing.assert_allclose(cam.position, [1.0, 2.0, 3.0], atol=1e-5)
    np.testing.assert_allclose(cam.fy, 30.0 / math.tan(math.radians(25.0)), rtol=1e-6)
    # Looking down -z with y up: world +x is screen right.
    cam = Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), width=32, height=32)
    uv, _ = cam.project(np.array([[0.1, 0.0, 0.0]]))
    assert uv[0, 0] > 16.0


def test_camera_errors():
    with pytest.raises(ValueError, match="width must be a positive integer"):
        Camera(0, 10, 1.0, 1.0, 0.0, 0.0, np.eye(4))
    with pytest.raises(ValueError, match="world_to_camera must have shape"):
        Camera(10, 10, 1.0, 1.0, 0.0, 0.0, np.eye(3))
    with pytest.raises(ValueError, match="must not be parallel"):
        Camera.look_at((0.0, 2.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="fov_deg must be in"):
        Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), fov_deg=180.0)
    with pytest.raises(ValueError, match="points must have shape"):
        Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0)).project(np.zeros((3, 2)))


def test_frame_points_sees_every_point():
    rng = np.random.default_rng(3)
    points = rng.uniform([-0.3, 0.0, -0.2], [0.3, 1.8, 0.2], (500, 3))
    points = np.vstack([points, [[1.5, 0.1, 0.5]]])  # a ball beside the avatar
    cam = frame_points(points, fov_deg=40.0, width=96, height=64)
    uv, z = cam.project(points)
    assert np.all(z > 0.0)
    assert np.all((uv >= 0.0) & (uv <= [96.0, 64.0]))


# ------------------------------------------------------------------------------------------- rasterizer


def test_isotropic_gaussian_renders_where_projection_predicts():
    cam = Camera.look_at((0.2, 0.3, 2.0), (0.0, 0.0, 0.0), width=64, height=48)
    mean = np.array([[0.13, -0.07, 0.05]], np.float32)
    out = rasterize(mean, _isotropic(0.04), np.ones((1, 3), np.float32), np.array([0.8], np.float32), cam,
                    device=DEVICE)
    (uv,), _ = cam.project(mean)
    ys, xs = np.mgrid[0:48, 0:64] + 0.5
    w = out.alpha
    centroid = np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()
    assert out.num_rendered == 1
    np.testing.assert_allclose(centroid, uv, atol=0.05)


def test_anisotropic_gaussian_has_projected_extent():
    cam = Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), width=64, height=64)
    rot = _random_rotations(np.random.default_rng(0), 1)[0]
    cov = (rot @ np.diag([0.09, 0.035, 0.015]) ** 2 @ rot.T).astype(np.float32)
    mean = np.array([0.02, -0.01, 0.0])
    out = rasterize(mean[None], cov[None], np.ones((1, 3)), np.array([0.9]), cam, device=DEVICE)

    # Expected 2D covariance from a finite-difference Jacobian of Camera.project + the 0.3 px low-pass.
    eps = 1e-4
    jac = np.stack([(cam.project((mean + e)[None])[0][0].astype(np.float64)
                     - cam.project((mean - e)[None])[0][0]) / (2 * eps) for e in np.eye(3) * eps], axis=1)
    expected = jac @ cov.astype(np.float64) @ jac.T + 0.3 * np.eye(2)
    # A 2D Gaussian cut at squared Mahalanobis radius 9 keeps E[r^2 | r^2 <= 9] / 2 of its variance.
    truncation = (2.0 - 11.0 * math.exp(-4.5)) / (1.0 - math.exp(-4.5)) / 2.0

    ys, xs = np.mgrid[0:64, 0:64] + 0.5
    w = out.alpha / out.alpha.sum()
    mx, my = (w * xs).sum(), (w * ys).sum()
    dx, dy = xs - mx, ys - my
    moments = np.array([[(w * dx * dx).sum(), (w * dx * dy).sum()], [(w * dx * dy).sum(), (w * dy * dy).sum()]])
    np.testing.assert_allclose(moments, truncation * expected, rtol=0.02, atol=0.02 * np.abs(expected).max())


@pytest.mark.parametrize("width, height, seed", [(64, 64, 0), (50, 37, 1), (64, 64, 2), (37, 50, 3)])
def test_matches_numpy_reference(width, height, seed):
    rng = np.random.default_rng(seed)
    scene = _random_scene(rng, 200)
    cam = Camera.look_at(rng.uniform(-0.5, 0.5, 3) + [0.0, 0.0, 2.5], (0.0, 0.0, 0.0), width=width, height=height)
    background = rng.uniform(0.0, 1.0, 3)
    out = rasterize(*scene, cam, background=background, device=DEVICE)
    ref = rasterize_reference(*scene, cam, background=background)

    assert out.rgb.shape == (height, width, 3) and out.rgb.dtype == np.float32
    assert out.alpha.shape == out.depth.shape == (height, width)
    assert _psnr(out.rgb, ref.rgb) >= 40.0
    assert _psnr(out.alpha, ref.alpha) >= 40.0
    # Float32 vs float64 may flip a Gaussian exactly at its 3-sigma edge in a rare pixel.
    assert np.mean(np.abs(out.alpha - ref.alpha) > 1e-3) < 0.01
    covered = (out.alpha > 0.05) & (ref.alpha > 0.05)
    assert covered.mean() > 0.3
    assert np.mean(np.abs(out.depth - ref.depth)[covered] > 1e-3) < 0.01
    assert np.all(out.depth[out.alpha == 0.0] == 0.0)
    assert out.num_rendered == ref.num_rendered
    assert abs(out.num_intersections - ref.num_intersections) <= 0.01 * ref.num_intersections


def test_front_to_back_order_regardless_of_input_order():
    cam = Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), width=32, height=32)
    means = np.array([[0.0, 0.0, -0.5], [0.0, 0.0, 0.5]], np.float32)  # blue far, red near
    colors = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], np.float32)
    covs = np.repeat(_isotropic(0.2), 2, axis=0)
    out = rasterize(means, covs, colors, np.array([0.99, 0.99], np.float32), cam, device=DEVICE)
    centre = out.rgb[16, 16]
    assert centre[0] > 0.95 and centre[2] < 0.05
    assert 2.5 <= out.depth[16, 16] < 2.6  # the red one's depth, plus a trace of the blue one
    out2 = rasterize(means[::-1], covs, colors[::-1], np.array([0.99, 0.99], np.float32), cam, device=DEVICE)
    np.testing.assert_array_equal(out.rgb, out2.rgb)


def test_culls_behind_camera_and_renders_background_for_empty_scene():
    cam = Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), width=20, height=18)
    behind = rasterize(np.array([[0.0, 0.0, 2.5]]), _isotropic(0.1), np.zeros((1, 3)), np.ones(1), cam,
                       background=(0.2, 0.4, 0.6), device=DEVICE)
    empty = rasterize(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), cam,
                      background=(0.2, 0.4, 0.6), device=DEVICE)
    for out in (behind, empty):
        assert out.num_rendered == 0 and out.num_intersections == 0
        np.testing.assert_allclose(out.rgb, np.broadcast_to([0.2, 0.4, 0.6], (18, 20, 3)), atol=1e-7)
        assert np.all(out.alpha == 0.0) and np.all(out.depth == 0.0)


def test_warp_inputs_match_numpy_inputs_and_cpu_threads_match_one_launch(monkeypatch):
    rng = np.random.default_rng(5)
    means, covs, colors, opacities = _random_scene(rng, 300)
    cam = Camera.look_at((0.3, 0.2, 2.5), (0.0, 0.0, 0.0), width=70, height=45)
    out = rasterize(means, covs, colors, opacities, cam, device=DEVICE)
    typed = rasterize(wp.array(means, dtype=wp.vec3, device=DEVICE), wp.array(covs, dtype=wp.mat33, device=DEVICE),
                      wp.array(colors, dtype=wp.vec3, device=DEVICE), wp.array(opacities, device=DEVICE), cam)
    flat = rasterize(wp.array(means, device=DEVICE), wp.array(covs, device=DEVICE), wp.array(colors, device=DEVICE),
                     wp.array(opacities, device=DEVICE), cam)
    monkeypatch.setattr(_rasterize_module, "_cpu_workers", lambda: 1)
    single = rasterize(means, covs, colors, opacities, cam, device=DEVICE)
    for other in (typed, flat, single):
        np.testing.assert_array_equal(out.rgb, other.rgb)
        np.testing.assert_array_equal(out.depth, other.depth)


def test_rasterize_errors():
    cam = Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), width=8, height=8)
    ok = dict(means=np.zeros((2, 3)), covariances=np.zeros((2, 3, 3)), colors=np.zeros((2, 3)), opacities=np.zeros(2))
    with pytest.raises(ValueError, match=r"means must have shape \(N, 3\), got \(2, 2\)"):
        rasterize(**{**ok, "means": np.zeros((2, 2))}, camera=cam, device=DEVICE)
    with pytest.raises(ValueError, match=r"covariances must have shape \(N, 3, 3\) with N = 2"):
        rasterize(**{**ok, "covariances": np.zeros((3, 3, 3))}, camera=cam, device=DEVICE)
    with pytest.raises(ValueError, match=r"opacities must have shape \(N,\) with N = 2"):
        rasterize(**{**ok, "opacities": np.zeros((2, 1))}, camera=cam, device=DEVICE)
    with pytest.raises(ValueError, match="colors must be a Warp array of vec3"):
        rasterize(**{**ok, "colors": wp.zeros(2, dtype=wp.vec4, device=DEVICE)}, camera=cam, device=DEVICE)
    with pytest.raises(ValueError, match=r"background must have shape \(3,\)"):
        rasterize(**ok, camera=cam, background=(1.0, 1.0), device=DEVICE)
    with pytest.raises(TypeError, match="camera must be a render.Camera"):
        rasterize(**ok, camera="cam", device=DEVICE)


def test_reference_projection_agrees_with_camera():
    rng = np.random.default_rng(7)
    means, covs, _, _ = _random_scene(rng, 10)
    cam = Camera.look_at((0.0, 0.5, 3.0), (0.0, 0.0, 0.0), width=40, height=30)
    uv, z, cov2d = project_covariances(means, covs, cam)
    uv_cam, z_cam = cam.project(means)
    np.testing.assert_allclose(uv, uv_cam, atol=1e-4)
    np.testing.assert_allclose(z, z_cam, rtol=1e-6)
    assert np.all(np.linalg.eigvalsh(cov2d) >= 0.3 - 1e-9)


def test_import_does_not_initialise_warp():
    code = "import render, warp._src.context as c; assert c.runtime is None, 'warp was initialised'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2])


# ---------------------------------------------------------------------------------------------------- SH


def test_sh_degree0_is_dc():
    rng = np.random.default_rng(0)
    dc = rng.uniform(-1.0, 1.0, (50, 1, 3)).astype(np.float32)
    dirs = rng.normal(size=(50, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    np.testing.assert_allclose(eval_sh(dc, dirs), np.maximum(0.5 + SH_C0 * dc[:, 0], 0.0), rtol=1e-6, atol=1e-7)


def test_sh_degree1_by_hand():
    x, y, z = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    sh = np.array([[[0.5, -0.2, 0.1], [0.3, 0.0, -0.4], [-0.1, 0.2, 0.6], [0.25, -0.5, 0.0]]], np.float32)
    expected = [0.5 + SH_C0 * sh[0, 0, c] - SH_C1 * y * sh[0, 1, c] + SH_C1 * z * sh[0, 2, c] - SH_C1 * x * sh[0, 3, c]
                for c in range(3)]
    np.testing.assert_allclose(eval_sh(sh, [[x, y, z]])[0], np.maximum(expected, 0.0), rtol=1e-6)


def test_sh_basis_is_orthonormal_up_to_degree3():
    # Fibonacci-sphere quadrature of <Y_i, Y_j>; eval_sh of 0.1 * e_k gives 0.5 + 0.1 Y_k (no clamping).
    m = 20000
    k = np.arange(m) + 0.5
    polar, azimuth = np.arccos(1.0 - 2.0 * k / m), math.pi * (1.0 + 5.0**0.5) * k
    dirs = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], 1)
    basis = np.empty((m, 16))
    for i in range(16):
        sh = np.zeros((m, 16, 3), np.float32)
        sh[:, i, 0] = 0.1
        basis[:, i] = (eval_sh(sh, dirs)[:, 0].astype(np.float64) - 0.5) / 0.1
    gram = 4.0 * math.pi * basis.T @ basis / m
    np.testing.assert_allclose(gram, np.eye(16), atol=2e-3)


def test_view_rotations_rotate_with_the_gaussian():
    rng = np.random.default_rng(1)
    sh = rng.normal(scale=0.3, size=(4, 16, 3)).astype(np.float32)
    means = rng.uniform(-1.0, 1.0, (4, 3))
    rot = _random_rotations(rng, 4)
    d0 = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    for i in range(4):
        rest = colors_from_sh(sh[i : i + 1], means[i : i + 1], means[i] - 2.0 * d0)
        # The Gaussian (its SH frame) and the camera both rotated by rot[i] about the Gaussian.
        moved = colors_from_sh(sh[i : i + 1], means[i : i + 1], means[i] - 2.0 * rot[i] @ d0, view_rotations=rot[i : i + 1])
        np.testing.assert_allclose(moved, rest, rtol=1e-5, atol=1e-6)
        assert not np.allclose(colors_from_sh(sh[i : i + 1], means[i : i + 1], means[i] - 2.0 * rot[i] @ d0), rest)


def test_sh_errors():
    with pytest.raises(ValueError, match=r"sh must have shape \(N, K, 3\) with K in"):
        eval_sh(np.zeros((2, 5, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="dirs must have shape"):
        eval_sh(np.zeros((2, 4, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="view_rotations must have shape"):
        colors_from_sh(np.zeros((2, 4, 3)), np.zeros((2, 3)), np.ones(3), view_rotations=np.eye(3))


# ------------------------------------------------------------------------------------------------- video


def test_video_odd_size_h264_yuv420p_atomic(tmp_path):
    rng = np.random.default_rng(0)
    frames = [to_uint8(rng.uniform(size=(25, 33, 3))) for _ in range(7)]
    path = tmp_path / "clip.mp4"
    assert write_video(path, iter(frames), fps=12.5) == 7
    assert read_video_frame_count(path) == 7
    info = probe_video(path)
    assert info["codec"] == "h264" and info["pix_fmt"] == "yuv420p"
    assert (info["width"], info["height"]) == (34, 26)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_video_writer_streams_and_cleans_up_on_error(tmp_path):
    path = tmp_path / "sub" / "stream.mp4"
    with VideoWriter(path, fps=10) as writer:
        for i in range(3):
            writer.append(np.full((16, 16, 3), 40 * i, np.uint8))
    assert read_video_frame_count(path) == 3

    failed = tmp_path / "failed.mp4"
    with pytest.raises(RuntimeError, match="boom"):
        with VideoWriter(failed, fps=10) as writer:
            writer.append(np.zeros((8, 8, 3), np.uint8))
            raise RuntimeError("boom")
    with pytest.raises(ValueError, match=r"frame 1 has shape \(8, 10, 3\), expected \(8, 8, 3\)"):
        with VideoWriter(failed, fps=10) as writer:
            writer.append(np.zeros((8, 8, 3), np.uint8))
            writer.append(np.zeros((8, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="frame must be uint8"):
        write_video(failed, [np.zeros((8, 8, 3), np.float32)], fps=10)
    with pytest.raises(ValueError, match="no frames were written"):
        write_video(failed, [], fps=10)
    with pytest.raises(ValueError, match="fps must be a positive number"):
        VideoWriter(failed, fps=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]
    assert sorted(p.name for p in path.parent.iterdir()) == ["stream.mp4"]


def test_to_uint8_clips_and_rounds():
    np.testing.assert_array_equal(to_uint8(np.array([-0.5, 0.0, 0.5, 1.0, 2.0, np.nan])), [0, 0, 128, 255, 255, 0])
