"""Real spherical-harmonics colours, degree 0 to 3, as the INRIA 3DGS ``eval_sh`` (NumPy)."""

from __future__ import annotations

import numpy as np

__all__ = ["SH_C0", "SH_C1", "SH_C2", "SH_C3", "eval_sh", "colors_from_sh"]

# The one home of the basis and its constants (gaussians imports nothing from render).
from gaussians.sh_rotation import SH_C0, SH_C1, SH_C2, SH_C3  # noqa: E402
from gaussians.sh_rotation import sh_basis as _sh_basis  # noqa: E402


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
