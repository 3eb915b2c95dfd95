"""Slow, obviously correct NumPy twin of ``render.rasterize`` (the test oracle).

Every pixel looks at every Gaussian in one global front-to-back order; no tiles. It applies the
same rules as the Warp kernels (``render._kernels``): near plane 0.01 m, 3DGS-clamped EWA Jacobian,
0.3 px low-pass, cull by the 3-sigma ellipse's bounding box, 3-sigma ellipse per pixel, alpha = min(0.99, o g),
skip alpha < 1/255, stop before the transmittance falls below 1e-4; optionally gsplat's antialiased
opacity compensation. Float64 throughout. Meant for <= a few thousand Gaussians at <= 100x100.
"""

from __future__ import annotations

import math

import numpy as np

from .camera import Camera
from .rasterize import RenderOutput

__all__ = ["rasterize_reference", "project_covariances"]

NEAR_PLANE = 0.01
LOW_PASS = 0.3
EXTENT_SIGMA = 3.0
ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
TRANSMITTANCE_MIN = 1.0e-4


def project_covariances(means, covariances, camera: Camera, low_pass: float = LOW_PASS) -> tuple:
    """EWA-project world covariances to the image.

    Args:
        means: Gaussian centres [m], shape (N, 3).
        covariances: World covariances [m^2], shape (N, 3, 3).
        camera: The camera.
        low_pass: Added to the 2D diagonal [px^2].

    Returns:
        ``(uv, depth, cov2d)``: pixel centres [px] (N, 2), camera depth [m] (N,), 2D covariances
        [px^2] (N, 2, 2), all float64 (garbage for points behind the camera).
    """
    means = np.asarray(means, dtype=np.float64)
    covariances = np.asarray(covariances, dtype=np.float64)
    t = camera.world_to_camera.astype(np.float64)
    r = t[:3, :3]
    p = means @ r.T + t[:3, 3]
    z = p[:, 2]
    safe_z = np.where(z > 0.0, z, 1.0)
    tan_x, tan_y = camera.tan_half_fov
    tx = np.clip(p[:, 0] / safe_z, -1.3 * tan_x, 1.3 * tan_x) * safe_z
    ty = np.clip(p[:, 1] / safe_z, -1.3 * tan_y, 1.3 * tan_y) * safe_z
    jac = np.zeros((len(means), 2, 3))
    jac[:, 0, 0] = camera.fx / safe_z
    jac[:, 0, 2] = -camera.fx * tx / safe_z**2
    jac[:, 1, 1] = camera.fy / safe_z
    jac[:, 1, 2] = -camera.fy * ty / safe_z**2
    m = jac @ r  # (N, 2, 3)
    cov2d = m @ covariances @ np.swapaxes(m, 1, 2) + low_pass * np.eye(2)
    uv = np.stack([camera.fx * p[:, 0] / safe_z + camera.cx, camera.fy * p[:, 1] / safe_z + camera.cy], axis=1)
    return uv, z, cov2d


def rasterize_reference(
    means, covariances, colors, opacities, camera: Camera, background=(1.0, 1.0, 1.0), antialiased: bool = False
) -> RenderOutput:
    """Render like ``render.rasterize`` by brute force; same arguments (NumPy arrays), same output.

    ``antialiased`` scales opacity ``o`` by ``sqrt(det(S) / det(S + 0.3 I))``, S the 2D covariance
    before the low-pass, as ``rasterize(..., antialiased=True)``.
    """
    means = np.asarray(means, dtype=np.float64)
    n = means.shape[0]
    covariances = np.asarray(covariances, dtype=np.float64).reshape(n, 3, 3)
    colors = np.asarray(colors, dtype=np.float64).reshape(n, 3)
    opacities = np.asarray(opacities, dtype=np.float64).reshape(n)
    bg = np.asarray(background, dtype=np.float64).reshape(3)
    h, w = camera.height, camera.width

    uv, z, cov2d = project_covariances(means, covariances, camera)
    if antialiased:
        raw = cov2d - LOW_PASS * np.eye(2)
        det = np.linalg.det(cov2d)  # Gaussians with det <= 0 are culled below
        opacities = opacities * np.sqrt(np.maximum(np.linalg.det(raw), 0.0) / np.where(det > 0.0, det, 1.0))
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)  # pixel centres, (H, W)

    transmittance = np.ones((h, w))
    done = np.zeros((h, w), dtype=bool)
    rgb = np.zeros((h, w, 3))
    weight_sum = np.zeros((h, w))
    depth_sum = np.zeros((h, w))
    num_rendered = 0
    num_intersections = 0
    for i in np.argsort(z, kind="stable"):
        if not z[i] >= NEAR_PLANE:
            continue
        (a, b), (_, c) = cov2d[i]
        det = a * c - b * b
        if not det > 0.0:
            continue
        ex, ey = math.ceil(EXTENT_SIGMA * math.sqrt(a)), math.ceil(EXTENT_SIGMA * math.sqrt(c))
        u, v = uv[i]
        x0, x1 = max(math.ceil(u - ex - 0.5), 0), min(math.floor(u + ex - 0.5), w - 1)
        y0, y1 = max(math.ceil(v - ey - 0.5), 0), min(math.floor(v + ey - 0.5), h - 1)
        if x0 > x1 or y0 > y1:
            continue
        num_rendered += 1
        num_intersections += (x1 // 16 - x0 // 16 + 1) * (y1 // 16 - y0 // 16 + 1)

        dx, dy = px - u, py - v
        mahalanobis = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
        alpha = np.minimum(ALPHA_MAX, opacities[i] * np.exp(-0.5 * mahalanobis))
        live = ~done & (mahalanobis <= EXTENT_SIGMA**2) & (alpha >= ALPHA_MIN)
        next_t = transmittance * (1.0 - alpha)
        done |= live & (next_t < TRANSMITTANCE_MIN)  # this Gaussian and all later ones are skipped
        live &= ~done
        wgt = np.where(live, alpha * transmittance, 0.0)
        rgb += wgt[..., None] * colors[i]
        weight_sum += wgt
        depth_sum += wgt * z[i]
        transmittance = np.where(live, next_t, transmittance)

    rgb += transmittance[..., None] * bg
    depth = np.divide(depth_sum, weight_sum, out=np.zeros_like(depth_sum), where=weight_sum > 0.0)
    return RenderOutput(
        rgb.astype(np.float32), (1.0 - transmittance).astype(np.float32), depth.astype(np.float32),
        num_rendered, num_intersections,
    )
