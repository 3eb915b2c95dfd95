"""Real spherical-harmonics colours, degree 0 to 3, as the INRIA 3DGS ``eval_sh`` (NumPy)."""

from __future__ import annotations

import numpy as np

__all__ = ["SH_C0", "SH_C1", "SH_C2", "SH_C3", "eval_sh", "colors_from_sh"]

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def _sh_basis(dirs: np.ndarray, k: int) -> np.ndarray:
    """The first ``k`` real SH basis values of unit ``dirs`` (N, 3) in 3DGS band order, shape (N, k)."""
    x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    basis = [np.full_like(x, SH_C0)]
    if k > 1:
        basis += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if k > 4:
        xx, yy, zz = x * x, y * y, z * z
        xy, yz, xz = x * y, y * z, x * z
        basis += [
            SH_C2[0] * xy,
            SH_C2[1] * yz,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * xz,
            SH_C2[4] * (xx - yy),
        ]
    if k > 9:
        basis += [
            SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * xy * z,
            SH_C3[2] * y * (4.0 * zz - xx - yy),
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            SH_C3[4] * x * (4.0 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3.0 * yy),
        ]
    return np.stack(basis, axis=1)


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
