"""Lattice cells shared by the fillers (avatar mesh / Gaussians, objects): particle volumes from cell shares."""

from __future__ import annotations

import numpy as np

__all__ = ["cell_volumes"]


def cell_volumes(positions: np.ndarray, spacing: float, inside_fraction) -> np.ndarray:
    """Rest volume per particle from its share of the ``spacing`` lattice cell it falls in.

    Args:
        positions: Particle positions [m], shape (P, 3).
        spacing: Cell size [m]; cells are ``floor(x / spacing)``.
        inside_fraction: ``f(cell_indices (C, 3) int64) -> (C,)`` fraction of each occupied cell
            inside the body, in [0, 1].

    Returns:
        Volumes [m^3], shape (P,), float32: ``spacing^3 * fraction / count``, floored at
        ``0.02 * spacing^3 / count``.
    """
    cells = np.floor(np.asarray(positions, np.float64) / spacing).astype(np.int64)
    uniq, inv, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    frac = np.clip(np.asarray(inside_fraction(uniq), np.float64), 0.02, 1.0)
    return (spacing**3 * frac[inv] / counts[inv]).astype(np.float32)
