"""Constitutive models: names, codes (the integer each particle carries) and their stress functions.

Every model is a Warp function ``tau(F, mu, lam)`` returning the Kirchhoff stress in
``sim/_kernels.py``; a particle picks one with its ``material`` code, so materials mix freely in one
scene and per-particle E, nu and density are honoured.

* ``fixed_corotated`` (default): ``tau = 2 mu (F - R) F^T + lam (J - 1) J I`` (Stomakhin et al. 2012).
* ``neo_hookean``: ``tau = mu (F F^T - I) + lam log(J) I`` (J clamped at 1e-4).
* ``linear_corotated``: ``P = 2 mu (F - R) + lam tr(R^T F - I) R`` ("corotated linear elasticity",
  for compliant regions such as garments and hair in the paper).
"""

from __future__ import annotations

import numpy as np

from ._kernels import MATERIAL_FIXED_COROTATED, MATERIAL_LINEAR_COROTATED, MATERIAL_NEO_HOOKEAN

__all__ = ["MATERIALS", "material_codes"]

#: Material name -> the integer code particles carry.
MATERIALS = {
    "fixed_corotated": MATERIAL_FIXED_COROTATED,
    "neo_hookean": MATERIAL_NEO_HOOKEAN,
    "linear_corotated": MATERIAL_LINEAR_COROTATED,
}


def material_codes(name: str, count: int) -> np.ndarray:
    """``count`` copies of the code of material ``name``, int32; ValueError naming the allowed ones."""
    if name not in MATERIALS:
        raise ValueError(f"material must be one of {', '.join(MATERIALS)}, got {name!r}")
    return np.full(count, MATERIALS[name], np.int32)
