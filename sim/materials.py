"""Constitutive models: names, codes (the integer each particle carries) and their stress functions.

Every model is a Warp function ``tau(F, mu, lam)`` returning the Kirchhoff stress in
``sim/_kernels/constitutive.py``; a particle picks one with its ``material`` code, so materials mix freely in one
scene and per-particle E, nu and density are honoured.

* ``fixed_corotated`` (default): ``tau = 2 mu (F - R) F^T + lam (J - 1) J I`` (Stomakhin et al. 2012).
* ``neo_hookean``: ``tau = mu (F F^T - I) + lam log(J) I`` (J clamped at 1e-4).
* ``linear_corotated``: ``P = 2 mu (F - R) + lam tr(R^T F - I) R`` ("corotated linear elasticity",
  for compliant regions such as garments and hair in the paper).
* ``von_mises``: elastoplastic. Elastic part StVK on the Hencky strain,
  ``tau = U (2 mu eps + lam tr(eps) I) U^T`` with ``eps = log S``, ``F = U S V^T`` (singular values
  clamped at 0.01 in the Piola stress, as in PhysGaussian, so inverted F is pushed back); after each F
  update the von Mises return mapping (as in PhysGaussian) projects the deviatoric Hencky strain
  back onto ``|dev eps| <= yield_stress / (2 mu)``, keeping ``tr eps`` (isochoric plastic flow):
  the discarded strain is permanent. ``yield_stress`` [Pa] (``ParticleSet.yield_stress``) bounds
  the Frobenius norm of the deviatoric Kirchhoff stress; a uniaxial yield stress ``sigma_y`` is
  ``yield_stress = sqrt(2/3) sigma_y``. ``yield_stress = 0`` means no plasticity (pure Hencky).
"""

from __future__ import annotations

import numpy as np

from ._kernels.constitutive import MATERIAL_FIXED_COROTATED, MATERIAL_LINEAR_COROTATED, MATERIAL_NEO_HOOKEAN, MATERIAL_VON_MISES

__all__ = ["MATERIALS", "material_codes", "von_mises_return_numpy"]

#: Material name -> the integer code particles carry.
MATERIALS = {
    "fixed_corotated": MATERIAL_FIXED_COROTATED,
    "neo_hookean": MATERIAL_NEO_HOOKEAN,
    "linear_corotated": MATERIAL_LINEAR_COROTATED,
    "von_mises": MATERIAL_VON_MISES,
}


def material_codes(name: str, count: int) -> np.ndarray:
    """``count`` copies of the code of material ``name``, int32; ValueError naming the allowed ones."""
    if name not in MATERIALS:
        raise ValueError(f"material must be one of {', '.join(MATERIALS)}, got {name!r}")
    return np.full(count, MATERIALS[name], np.int32)


def von_mises_return_numpy(F: np.ndarray, mu: float, yield_stress: float) -> np.ndarray:
    """NumPy reference (float64) of the von Mises return mapping on ``F`` of shape (..., 3, 3).

    The same projection as the solver's ``von_mises_return`` (see the module docstring); returns the
    projected elastic ``F``, shape (..., 3, 3).
    """
    F = np.asarray(F, np.float64)
    if yield_stress <= 0 or mu <= 0:
        return F.copy()
    U, s, Vt = np.linalg.svd(F)
    # proper rotations with the sign carried by the smallest singular value (Warp's svd3 convention)
    flip = np.linalg.det(U @ Vt) < 0
    s = np.where(flip[..., None], s * np.array([1.0, 1.0, -1.0]), s)
    U = np.where(flip[..., None, None], U * np.array([1.0, 1.0, -1.0]), U)
    e = np.log(np.maximum(np.abs(s), 1e-6))
    mean = e.mean(-1, keepdims=True)
    dev = e - mean
    norm = np.linalg.norm(dev, axis=-1, keepdims=True)
    radius = yield_stress / (2.0 * mu)
    e = np.where(norm > radius, mean + dev * radius / np.maximum(norm, 1e-30), e)
    out = U @ (np.copysign(np.exp(e), s)[..., None] * Vt)
    return np.where(norm[..., None] > radius, out, F)
