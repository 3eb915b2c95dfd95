"""Real spherical-harmonics colours, degree 0 to 3, as the INRIA 3DGS ``eval_sh``.

``eval_sh`` / ``colors_from_sh`` are the NumPy reference; ``colors_from_sh_device`` is the Warp
twin (kernel ``render._kernels.sh_colors``) that evaluates on the device, so per-frame SH, rotations
and colours never pass through the host.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from . import _kernels as _k
from ._arrays import resolve_device, to_warp

__all__ = ["SH_C0", "SH_C1", "SH_C2", "SH_C3", "eval_sh", "colors_from_sh", "colors_from_sh_device"]

# The one home of the basis and its constants (gaussians imports nothing from render).
from gaussians.core.sh_rotation import SH_C0, SH_C1, SH_C2, SH_C3  # noqa: E402
from gaussians.core.sh_rotation import sh_basis as _sh_basis  # noqa: E402


def eval_sh(sh, dirs) -> np.ndarray:
    """Colours of SH coefficients seen along ``dirs``: ``max(0, 0.5 + sum_k sh_k Y_k(dir))``.

    Args:
        sh: SH coefficients, shape (N, K, 3), K in {1, 4, 9, 16} (degree 0 to 3), band order of 3DGS.
        dirs: Unit view directions from the camera to each Gaussian, shape (N, 3).

    Returns:
        RGB, shape (N, 3), float32, >= 0.
    """
    sh = np.asarray(sh)
    dirs = np.asarray(dirs, dtype=np.float64)
    if sh.ndim != 3 or sh.shape[2] != 3 or sh.shape[1] not in (1, 4, 9, 16):
        raise ValueError(f"sh must have shape (N, K, 3) with K in (1, 4, 9, 16), got {sh.shape}")
    if dirs.shape != (sh.shape[0], 3):
        raise ValueError(f"dirs must have shape (N, 3) with N = {sh.shape[0]} (as sh), got {dirs.shape}")
    basis = _sh_basis(dirs, sh.shape[1])
    rgb = 0.5 + np.einsum("nk,nkc->nc", basis, sh.astype(np.float64))
    return np.maximum(rgb, 0.0).astype(np.float32)


def colors_from_sh(sh, means, camera_position, view_rotations=None) -> np.ndarray:
    """View-dependent colours of Gaussians seen from ``camera_position``.

    Args:
        sh: SH coefficients, shape (N, K, 3), K in {1, 4, 9, 16}.
        means: Gaussian centres in the world [m], shape (N, 3).
        camera_position: Camera centre in the world [m], shape (3,).
        view_rotations: Optional per-Gaussian rotations from the Gaussian's rest (SH) frame to the
            world, shape (N, 3, 3); the world view direction ``d`` is evaluated as ``R^T d``
            (for deformed Gaussians whose SH were fitted at rest).

    Returns:
        RGB, shape (N, 3), float32, >= 0.
    """
    means = np.asarray(means, dtype=np.float64)
    if means.ndim != 2 or means.shape[1] != 3:
        raise ValueError(f"means must have shape (N, 3), got {means.shape}")
    position = np.asarray(camera_position, dtype=np.float64)
    if position.shape != (3,):
        raise ValueError(f"camera_position must have shape (3,), got {position.shape}")
    if np.ndim(sh) < 1 or np.shape(sh)[0] != means.shape[0]:
        raise ValueError(f"sh must have shape (N, K, 3) with N = {means.shape[0]} (as means), got {np.shape(sh)}")
    dirs = means - position
    norm = np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs = np.divide(dirs, norm, out=np.zeros_like(dirs), where=norm > 0.0)
    if view_rotations is not None:
        rotations = np.asarray(view_rotations, dtype=np.float64)
        if rotations.shape != (means.shape[0], 3, 3):
            raise ValueError(
                f"view_rotations must have shape (N, 3, 3) with N = {means.shape[0]} (as means), got {rotations.shape}"
            )
        dirs = np.einsum("nji,nj->ni", rotations, dirs)
    return eval_sh(sh, dirs)


def _sh_to_warp(sh, n: int, device) -> wp.array:
    """``sh`` as a (N, K) ``wp.vec3`` Warp array on ``device``; no copy for matching Warp arrays."""
    if isinstance(sh, wp.array):
        if sh.device != device:
            raise ValueError(f"sh is on device {sh.device}, expected {device}")
        if sh.dtype == wp.float32 and sh.ndim == 3 and sh.shape[2] == 3:
            if not sh.is_contiguous:
                raise ValueError("sh must be a contiguous Warp array")
            sh = sh.view(wp.vec3)
        if sh.dtype != wp.vec3 or sh.ndim != 2:
            raise ValueError(f"sh must be a Warp array of vec3 with shape (N, K) or float32 with shape (N, K, 3), "
                             f"got dtype {sh.dtype.__name__} with shape {sh.shape}")
        array = sh
    else:
        host = np.asarray(sh, dtype=np.float32)
        if host.ndim != 3 or host.shape[2] != 3:
            raise ValueError(f"sh must have shape (N, K, 3) with K in (1, 4, 9, 16), got {host.shape}")
        array = wp.array(np.ascontiguousarray(host), dtype=wp.vec3, device=device)
    if array.shape[1] not in (1, 4, 9, 16) or array.shape[0] != n:
        raise ValueError(f"sh must have shape (N, K, 3) with N = {n} (as means) and K in (1, 4, 9, 16), "
                         f"got {(*array.shape, 3)}")
    return array


def colors_from_sh_device(sh, means, camera_position, view_rotations=None, device=None,
                          out: wp.array | None = None) -> wp.array:
    """``colors_from_sh`` evaluated on a Warp device (float32), for ``render.rasterize``'s ``colors``.

    Array arguments are NumPy-like (uploaded) or Warp arrays already on ``device`` (used in place).

    Args:
        sh: SH coefficients, shape (N, K, 3) float32, or a ``wp.vec3`` Warp array of shape (N, K);
            K in {1, 4, 9, 16} (degree 0 to 3), 3DGS band order.
        means: Gaussian centres in the world [m], shape (N, 3) float32, or ``wp.vec3`` of shape (N,).
        camera_position: Camera centre in the world [m], shape (3,).
        view_rotations: None, or per-Gaussian rotations from the Gaussian's rest (SH) frame to the
            world, shape (N, 3, 3) float32 or ``wp.mat33`` of shape (N,); the world view direction
            ``d`` is evaluated as ``R^T d`` (e.g. ``pipeline.deform.DeformedGaussians.rotations``).
        device: Warp device; ``None`` = the device of the Warp inputs, else ``wp.get_preferred_device()``.
        out: Optional ``wp.vec3`` array of shape (N,) on ``device`` to write into (reused across frames).

    Returns:
        RGB, ``wp.vec3`` Warp array of shape (N,) on ``device``, >= 0 (``out`` when given); the
        launch may still be running (stream-ordered before later work on the device).
    """
    device = resolve_device(device, (sh, means, view_rotations))
    means_wp = to_warp("means", means, wp.vec3, None, device)
    n = means_wp.shape[0]
    sh_wp = _sh_to_warp(sh, n, device)
    position = np.asarray(camera_position, dtype=np.float32)
    if position.shape != (3,):
        raise ValueError(f"camera_position must have shape (3,), got {position.shape}")
    if view_rotations is None:
        rotations = wp.empty(1, dtype=wp.mat33, device=device)  # not read
    else:
        rotations = to_warp("view_rotations", view_rotations, wp.mat33, n, device)
    if out is None:
        out = wp.empty(n, dtype=wp.vec3, device=device)
    elif not isinstance(out, wp.array) or out.dtype != wp.vec3 or out.shape != (n,) or out.device != device:
        raise ValueError(f"out must be a Warp array of vec3 with shape ({n},) on {device}, got "
                         f"{getattr(out, 'dtype', type(out)).__name__} {getattr(out, 'shape', '')}")
    if n > 0:
        wp.launch(_k.sh_colors, n, inputs=[sh_wp, means_wp, wp.vec3(position), rotations,
                                           int(view_rotations is not None)], outputs=[out], device=device)
    return out
