"""Rotation of real spherical-harmonics colour coefficients (3DGS band order, degree 0 to 3).

A rigid rotation ``R`` of a Gaussian must also rotate its view-dependent colour: the rotated
coefficients ``sh'`` seen along ``R d`` must give the colour the original ``sh`` gave along ``d``.
Each band ``l`` of the real SH basis is closed under rotation, so ``Y_l(R^T e) = M_l Y_l(e)`` for a
``(2l+1, 2l+1)`` matrix ``M_l`` and ``sh'_l = M_l^T sh_l``. ``M_l^T`` is found here by a least-squares
fit (exact up to rounding: the system is consistent) of ``Y_l(R^T e_i) = Y_l(e_i) M_l^T`` over 64
evenly spread unit directions ``e_i`` (well over the ``2 (2l + 1)`` needed).

The basis is the INRIA 3DGS one (constants and band order); this module is its one home, and
``render.sh.eval_sh`` evaluates colours with ``sh_basis`` (``gaussians`` does not import ``render``).
NumPy only.
"""

from __future__ import annotations

import numpy as np

from gaussians.core.types import SH_C0
from gaussians.objects.primitives import fibonacci_sphere

__all__ = ["rotate_sh", "sh_basis", "band_rotation_matrices", "SH_C0", "SH_C1", "SH_C2", "SH_C3"]

SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
         1.445305721320277, -0.5900435899266435)

#: Fit directions per band fit (> 2 * (2 * 3 + 1) = 14 for degree 3).
_FIT_DIRECTIONS = 64


def sh_basis(dirs: np.ndarray, k: int) -> np.ndarray:
    """The first ``k`` real SH basis values of unit directions, 3DGS band order.

    Args:
        dirs: Unit directions, shape (N, 3).
        k: Number of coefficients, one of 1, 4, 9, 16 (degree 0 to 3).

    Returns:
        Basis values ``Y_k(dir)``, shape (N, k), float64.
    """
    if k not in (1, 4, 9, 16):
        raise ValueError(f"k must be one of 1, 4, 9, 16 (SH degree 0 to 3), got {k}")
    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"dirs must have shape (N, 3), got {d.shape}")
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    basis = [np.full_like(x, SH_C0)]
    if k > 1:
        basis += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if k > 4:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        basis += [SH_C2[0] * xy, SH_C2[1] * yz, SH_C2[2] * (2.0 * zz - xx - yy), SH_C2[3] * xz, SH_C2[4] * (xx - yy)]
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


def band_rotation_matrices(rotation: np.ndarray, degree: int) -> list[np.ndarray]:
    """The per-band matrices ``X_l = M_l^T`` with ``sh'_l = X_l sh_l`` for a rotation (module docstring).

    Args:
        rotation: Proper rotation matrix ``R``, shape (3, 3).
        degree: Highest SH degree, 0 to 3.

    Returns:
        ``degree + 1`` matrices, band ``l`` of shape (2l+1, 2l+1), float64 (band 0 is ``[[1]]``).
    """
    r = np.asarray(rotation, dtype=np.float64)
    k = (degree + 1) ** 2
    e = fibonacci_sphere(_FIT_DIRECTIONS)
    a = sh_basis(e, k)  # Y(e_i)
    b = sh_basis(e @ r, k)  # Y(R^T e_i): row i is (R^T e_i)^T = e_i^T R
    out = [np.ones((1, 1))]
    for band in range(1, degree + 1):
        lo, hi = band * band, (band + 1) * (band + 1)
        m_t, *_ = np.linalg.lstsq(a[:, lo:hi], b[:, lo:hi], rcond=None)  # Y(R^T e) = Y(e) M^T
        out.append(m_t)
    return out


def rotate_sh(sh: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Rotate SH colour coefficients by ``R``: colour of the result along ``R d`` = colour of ``sh`` along ``d``.

    Args:
        sh: SH coefficients, shape (N, K, 3), K in {1, 4, 9, 16}, 3DGS band order (``GaussianCloud.sh``).
        rotation: Proper rotation ``R`` (orthonormal, det +1), shape (3, 3), the rotation applied to
            the Gaussians (world_new = R world_old).

    Returns:
        The rotated coefficients, shape (N, K, 3), the dtype of ``sh`` (computed in float64). Band 0
        (the DC colour) is unchanged; degree 0 input is returned as a copy.

    Raises:
        ValueError: for a bad shape, or a matrix that is not a proper rotation (to 1e-5).
    """
    sh = np.asarray(sh)
    if sh.ndim != 3 or sh.shape[2] != 3 or sh.shape[1] not in (1, 4, 9, 16):
        raise ValueError(f"sh must have shape (N, K, 3) with K in (1, 4, 9, 16), got {sh.shape}")
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if err > 1e-5 or det <= 0:
        raise ValueError(f"rotation must be a proper rotation (orthonormal, det +1), got |R^T R - I| = {err:.3g}, "
                         f"det = {det:.6g}")
    degree = int(round(np.sqrt(sh.shape[1]))) - 1
    out = sh.astype(np.float64, copy=True)
    for band, x in enumerate(band_rotation_matrices(r, degree)):
        if band == 0:
            continue
        lo, hi = band * band, (band + 1) * (band + 1)
        # sum_i sh'_i Y_i(e) = sum_j sh_j Y_j(R^T e) = sum_j sh_j sum_i M_ji Y_i(e)  =>  sh' = M^T sh = X sh
        out[:, lo:hi, :] = np.einsum("ij,njc->nic", x, sh[:, lo:hi, :].astype(np.float64))
    return out.astype(sh.dtype, copy=False)


def rotate_sh_each(sh: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """``rotate_sh`` with a rotation per Gaussian (a deformed cloud's SH into the world frame).

    Args:
        sh: SH coefficients, shape (N, K, 3), K in {1, 4, 9, 16}, 3DGS band order.
        rotations: Proper rotations ``R_n`` (rest -> world), shape (N, 3, 3).

    Returns:
        Shape (N, K, 3), the dtype of ``sh``: Gaussian n's colour along ``R_n d`` is ``sh``'s along ``d``.
    """
    sh = np.asarray(sh)
    r = np.asarray(rotations, dtype=np.float64)
    if sh.ndim != 3 or sh.shape[2] != 3 or sh.shape[1] not in (1, 4, 9, 16):
        raise ValueError(f"sh must have shape (N, K, 3) with K in (1, 4, 9, 16), got {sh.shape}")
    if r.shape != (sh.shape[0], 3, 3):
        raise ValueError(f"rotations must have shape ({sh.shape[0]}, 3, 3), got {r.shape}")
    k = sh.shape[1]
    out = sh.astype(np.float64, copy=True)
    if k == 1:
        return out.astype(sh.dtype, copy=False)
    e = fibonacci_sphere(_FIT_DIRECTIONS)
    a = sh_basis(e, k)
    rotated = np.einsum("ej,njk->nek", e, r)  # row e of n: e^T R_n = (R_n^T e)^T
    b = sh_basis(rotated.reshape(-1, 3), k).reshape(len(r), len(e), k)
    for band in range(1, int(round(np.sqrt(k)))):
        lo, hi = band * band, (band + 1) * (band + 1)
        pinv = np.linalg.pinv(a[:, lo:hi])  # (2l+1, E): the same fit as band_rotation_matrices, per Gaussian
        m_t = np.einsum("ie,nej->nij", pinv, b[:, :, lo:hi])  # M_n^T = X_n
        out[:, lo:hi, :] = np.einsum("nij,njc->nic", m_t, sh[:, lo:hi, :].astype(np.float64))
    return out.astype(sh.dtype, copy=False)
