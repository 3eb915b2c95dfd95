"""``render.colors_from_sh_device`` (Warp kernel ``sh_colors``) against the NumPy ``colors_from_sh``.

Device: ``$PIAVATAR_TEST_DEVICE`` (default cpu; ``bench/gpu/render.sh`` runs this file on cuda:0).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import warp as wp

from render import Camera, colors_from_sh, colors_from_sh_device, concatenate_gaussians, ground_checkerboard, rasterize

DEVICE = os.environ.get("PIAVATAR_TEST_DEVICE", "cpu")


def _random_rotations(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0  # proper rotations
    return q.astype(np.float32)


def _inputs(rng, n, k):
    sh = rng.normal(scale=0.6, size=(n, k, 3)).astype(np.float32)
    means = rng.uniform(-1.0, 1.0, (n, 3)).astype(np.float32)
    camera = np.array([0.25, -0.5, 2.5])  # exact in float32
    means[0] = camera  # a Gaussian at the camera centre: zero view direction
    return sh, means, camera, _random_rotations(rng, n)


@pytest.mark.parametrize("degree, rotated", [(d, r) for d in range(4) for r in (False, True)])
def test_device_colours_match_the_numpy_reference(degree, rotated):
    rng = np.random.default_rng(degree + 10 * rotated)
    n, k = 500, (degree + 1) ** 2
    sh, means, camera, rotations = _inputs(rng, n, k)
    rotations = rotations if rotated else None
    expected = colors_from_sh(sh, means, camera, view_rotations=rotations)
    got = colors_from_sh_device(sh, means, camera, rotations, device=DEVICE)
    assert got.dtype == wp.vec3 and got.shape == (n,) and str(got.device) == str(wp.get_device(DEVICE))
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-5, rtol=0)
    assert (expected == 0.0).any() and (expected > 0.5).any()  # the clamp at 0 is exercised
    if degree > 0 and rotated:  # the rotation matters: the unrotated colours differ
        unrotated = colors_from_sh(sh, means, camera)
        assert np.abs(unrotated - expected).max() > 0.3


def test_warp_inputs_are_used_in_place_and_out_is_written():
    rng = np.random.default_rng(3)
    n = 300
    sh, means, camera, rotations = _inputs(rng, n, 16)
    expected = colors_from_sh(sh, means, camera, view_rotations=rotations)
    with wp.ScopedDevice(DEVICE):
        flat_sh = wp.array(sh)  # float32 (N, K, 3)
        vec_sh = wp.array(sh, dtype=wp.vec3)  # vec3 (N, K)
        means_wp = wp.array(means, dtype=wp.vec3)
        rotations_wp = wp.array(rotations, dtype=wp.mat33)
        out = wp.zeros(n, dtype=wp.vec3)
    for s in (flat_sh, vec_sh):
        got = colors_from_sh_device(s, means_wp, camera, rotations_wp, out=out)  # device inferred
        assert got is out
        np.testing.assert_allclose(out.numpy(), expected, atol=1e-5, rtol=0)
    empty = colors_from_sh_device(np.zeros((0, 4, 3)), np.zeros((0, 3)), camera, device=DEVICE)
    assert empty.shape == (0,)


def test_device_colours_render_like_host_colours_with_the_ground():
    rng = np.random.default_rng(4)
    n = 200
    sh, means, _, rotations = _inputs(rng, n, 16)
    means *= 0.5
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    covs = np.einsum("nij,nj,nkj->nik", q, rng.uniform(0.02, 0.1, (n, 3)) ** 2, q).astype(np.float32)
    opac = rng.uniform(0.3, 0.9, n).astype(np.float32)
    cam = Camera.look_at((0.4, 0.6, 2.6), (0.0, 0.0, 0.0), width=48, height=40)
    ground = ground_checkerboard(0.5, 0.5, spacing_m=0.25, height_m=-0.6)
    host = rasterize(*concatenate_gaussians(
        (means, covs, colors_from_sh(sh, means, cam.position, rotations), opac), ground), cam, device=DEVICE)
    with wp.ScopedDevice(DEVICE):
        means_wp, covs_wp = wp.array(means, dtype=wp.vec3), wp.array(covs, dtype=wp.mat33)
    colors = colors_from_sh_device(sh, means_wp, cam.position, rotations)
    splats = concatenate_gaussians((means_wp, covs_wp, colors, opac), ground)
    assert all(isinstance(a, wp.array) for a in splats) and splats[0].shape == (n + len(ground[0]),)
    device = rasterize(*splats, cam)
    assert host.alpha.mean() > 0.2
    np.testing.assert_allclose(device.rgb, host.rgb, atol=1e-5)
    np.testing.assert_allclose(device.alpha, host.alpha, atol=1e-6)


def test_device_colour_errors():
    sh, means, camera = np.zeros((4, 9, 3)), np.zeros((4, 3)), np.zeros(3)
    with pytest.raises(ValueError, match=r"sh must have shape \(N, K, 3\) with N = 4 \(as means\) and K in"):
        colors_from_sh_device(np.zeros((4, 5, 3)), means, camera, device=DEVICE)
    with pytest.raises(ValueError, match=r"sh must have shape \(N, K, 3\) with N = 4 \(as means\)"):
        colors_from_sh_device(np.zeros((3, 9, 3)), means, camera, device=DEVICE)
    with pytest.raises(ValueError, match=r"sh must have shape \(N, K, 3\) with K in"):
        colors_from_sh_device(np.zeros((4, 9)), means, camera, device=DEVICE)
    with pytest.raises(ValueError, match=r"sh must be a Warp array of vec3 with shape \(N, K\)"):
        colors_from_sh_device(wp.zeros((4, 9), dtype=float, device=DEVICE), means, camera, device=DEVICE)
    with pytest.raises(ValueError, match=r"camera_position must have shape \(3,\)"):
        colors_from_sh_device(sh, means, np.zeros(2), device=DEVICE)
    with pytest.raises(ValueError, match=r"view_rotations must have shape \(N, 3, 3\) with N = 4"):
        colors_from_sh_device(sh, means, camera, np.zeros((3, 3, 3)), device=DEVICE)
    with pytest.raises(ValueError, match=r"out must be a Warp array of vec3 with shape \(4,\)"):
        colors_from_sh_device(sh, means, camera, device=DEVICE, out=wp.zeros(5, dtype=wp.vec3, device=DEVICE))
    with pytest.raises(ValueError, match=r"parts\[1\] colors must have shape \(N, 3\) with N = 2 \(as means\)"):
        device_part = (wp.zeros(3, dtype=wp.vec3, device=DEVICE), np.zeros((3, 3, 3)), np.zeros((3, 3)), np.zeros(3))
        concatenate_gaussians(device_part, (np.zeros((2, 3)), np.zeros((2, 3, 3)), np.zeros((3, 3)), np.zeros(2)))
