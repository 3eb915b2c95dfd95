"""The Warp rasterizer on CUDA against the NumPy reference (skipped without a CUDA device)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from render import Camera, rasterize, rasterize_reference

pytestmark = pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA device")


def _scene(rng, n):
    means = rng.uniform(-0.6, 0.6, (n, 3))
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    s = rng.uniform(0.01, 0.12, (n, 3))
    covariances = np.einsum("nij,nj,nkj->nik", q, s**2, q)
    return tuple(a.astype(np.float32) for a in (means, covariances, rng.uniform(0, 1, (n, 3)), rng.uniform(0.2, 1, n)))


def _psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - b) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)


@pytest.mark.parametrize("width, height, seed", [(64, 64, 0), (50, 37, 1)])
def test_cuda_matches_numpy_reference(width, height, seed):
    rng = np.random.default_rng(seed)
    scene = _scene(rng, 200)
    cam = Camera.look_at(rng.uniform(-0.5, 0.5, 3) + [0.0, 0.0, 2.5], (0.0, 0.0, 0.0), width=width, height=height)
    out = rasterize(*scene, cam, background=(0.3, 0.2, 0.1), device="cuda:0")
    ref = rasterize_reference(*scene, cam, background=(0.3, 0.2, 0.1))
    assert _psnr(out.rgb, ref.rgb) >= 40.0
    assert _psnr(out.alpha, ref.alpha) >= 40.0
    covered = (out.alpha > 0.05) & (ref.alpha > 0.05)
    assert np.mean(np.abs(out.depth - ref.depth)[covered] > 1e-3) < 0.01
    assert out.num_rendered == ref.num_rendered


def test_cuda_device_arrays_are_used_in_place():
    rng = np.random.default_rng(2)
    means, covs, colors, opacities = _scene(rng, 500)
    cam = Camera.look_at((0.2, 0.1, 2.5), (0.0, 0.0, 0.0), width=96, height=80)
    host = rasterize(means, covs, colors, opacities, cam, device="cuda:0")
    with wp.ScopedDevice("cuda:0"):
        arrays = [wp.array(means, dtype=wp.vec3), wp.array(covs, dtype=wp.mat33), wp.array(colors, dtype=wp.vec3),
                  wp.array(opacities)]
    device = rasterize(*arrays, cam)  # device inferred from the arrays
    np.testing.assert_array_equal(host.rgb, device.rgb)
    assert host.num_intersections == device.num_intersections > 0
