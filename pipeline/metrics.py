"""Pose-following metrics: simulated surface Gaussians against the LBS of their canonical positions.

As the PIAvatar authors compute them: ``d_p = |x_sim,p - x_target,p|`` over the avatar's surface
Gaussians only; "MSE" in the paper's table is ``mean(d)`` (a mean distance, here ``mean_m``),
``rmse_m = sqrt(mean(d^2))`` and ``pck_Ncm`` the fraction with ``d < N cm``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PCK_THRESHOLDS_M", "tracking_metrics"]

#: PCK thresholds [m] and their metric names.
PCK_THRESHOLDS_M = {"pck_1cm": 0.01, "pck_2cm": 0.02, "pck_3cm": 0.03}


def tracking_metrics(simulated: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """Mean distance, RMSE and PCK@1/2/3 cm between two point sets.

    Args:
        simulated: Simulated surface-Gaussian positions [m], shape (N, 3).
        target: Target positions [m] (LBS of the canonical positions under the target pose), shape (N, 3).

    Returns:
        ``{"mean_m", "rmse_m", "pck_1cm", "pck_2cm", "pck_3cm"}`` as Python floats.
    """
    simulated = np.asarray(simulated, np.float64)
    target = np.asarray(target, np.float64)
    if simulated.shape != target.shape or simulated.ndim != 2 or simulated.shape[1] != 3 or len(simulated) == 0:
        raise ValueError(f"simulated and target must both have shape (N > 0, 3), got {simulated.shape} and {target.shape}")
    d = np.linalg.norm(simulated - target, axis=1)
    out = {"mean_m": float(d.mean()), "rmse_m": float(np.sqrt(np.mean(d * d)))}
    for name, tau in PCK_THRESHOLDS_M.items():
        out[name] = float(np.mean(d < tau))
    return out
