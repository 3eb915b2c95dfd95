"""Linear blend skinning reference (NumPy) and skinning-weight utilities.

The simulator has its own Warp version; this one is the test oracle and the asset-preparation tool.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lbs_numpy", "topk_weights", "dense_weights", "posed_heads"]


def lbs_numpy(points: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Linear blend skinning ``x = sum_k w_k S[idx_k] @ [p, 1]``.

    Args:
        points: Canonical positions [m], shape (P, 3).
        skin_indices: Joint indices, shape (P, k), integer.
        skin_weights: Weights (rows sum to 1), shape (P, k).
        s: Per-joint skinning transforms, shape (J, 4, 4).

    Returns:
        Posed positions [m], shape (P, 3), float32 (computed in float64).
    """
    points = np.asarray(points, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {points.shape}")
    if skin_indices.shape != skin_weights.shape or skin_indices.shape[0] != points.shape[0]:
        raise ValueError(
            f"skin_indices and skin_weights must both have shape ({points.shape[0]}, k), "
            f"got {skin_indices.shape} and {skin_weights.shape}"
        )
    if s.ndim != 3 or s.shape[1:] != (4, 4):
        raise ValueError(f"s must have shape (J, 4, 4), got {s.shape}")
    blended = np.einsum("pk,pkij->pij", np.asarray(skin_weights, np.float64), s[skin_indices])  # (P, 4, 4)
    out = np.einsum("pij,pj->pi", blended[:, :3, :3], points) + blended[:, :3, 3]
    return out.astype(np.float32)


def dense_weights(indices: np.ndarray, weights: np.ndarray, num_joints: int) -> np.ndarray:
    """Scatter sparse (index, weight) pairs into dense per-joint weights (duplicates add up).

    Args:
        indices: Joint indices, shape (N, M), integer in [0, num_joints).
        weights: Weights, shape (N, M).
        num_joints: J.

    Returns:
        Dense weights, shape (N, J), float64.
    """
    n = indices.shape[0]
    flat = (np.arange(n)[:, None] * num_joints + indices).ravel()
    dense = np.bincount(flat, weights=np.asarray(weights, np.float64).ravel(), minlength=n * num_joints)
    return dense.reshape(n, num_joints)


def topk_weights(dense: np.ndarray, k: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Keep the ``k`` largest weights per row and renormalise them to sum to 1.

    Args:
        dense: Non-negative per-joint weights, shape (N, J); every row must have a positive sum.
        k: Number of influences kept (padded with zero-weight joint 0 when J < k).

    Returns:
        ``(indices (N, k) int32, weights (N, k) float32)``, sorted by decreasing weight.
    """
    dense = np.asarray(dense, dtype=np.float64)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    n, j = dense.shape
    if j < k:
        dense = np.concatenate([dense, np.zeros((n, k - j))], axis=1)
    idx = np.argpartition(-dense, k - 1, axis=1)[:, :k]
    w = np.take_along_axis(dense, idx, axis=1)
    order = np.argsort(-w, axis=1, kind="stable")
    idx = np.take_along_axis(idx, order, axis=1)
    w = np.take_along_axis(w, order, axis=1)
    total = w.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        bad = int(np.flatnonzero(total[:, 0] <= 0)[0])
        raise ValueError(f"every row of dense weights must have a positive sum, got {total[bad, 0]} at row {bad}")
    w = w / total
    idx = np.where(idx >= j, 0, idx)
    # Renormalise in float32 so that rows sum to 1 in the stored precision.
    w32 = w.astype(np.float32)
    w32[:, 0] += np.float32(1.0) - w32.sum(axis=1)
    return idx.astype(np.int32), w32


def posed_heads(heads: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Posed joint heads ``S[j] @ [h_j, 1]``.

    Args:
        heads: Rest joint heads [m], shape (J, 3).
        s: Skinning transforms, shape (..., J, 4, 4).

    Returns:
        Posed heads [m], shape (..., J, 3), float64.
    """
    s = np.asarray(s, dtype=np.float64)
    return np.einsum("...jab,jb->...ja", s[..., :3, :3], np.asarray(heads, np.float64)) + s[..., :3, 3]
