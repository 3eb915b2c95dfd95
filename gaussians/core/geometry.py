"""Small vectorised geometry helpers (NumPy only): quaternions, frames, triangle meshes.

Quaternions are ``(w, x, y, z)``; rotation matrices act on column vectors.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "shortest_arc",
    "quat_from_matrix",
    "matrix_from_quat",
    "quat_from_axis_angle",
    "quat_multiply",
    "quat_conjugate",
    "quat_slerp",
    "frames_from_normals",
    "triangle_areas",
    "vertex_normals",
    "mesh_volume",
    "orthonormalize",
    "rot_about",
]


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) with w >= 0 of rotation matrices.

    Args:
        r: Rotation matrices, shape (..., 3, 3).

    Returns:
        Quaternions, shape (..., 4), float64.
    """
    r = np.asarray(r, dtype=np.float64)
    m00, m01, m02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    m10, m11, m12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    m20, m21, m22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # Four candidate solutions (Shepperd); pick the best conditioned one per matrix.
    cand = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )  # (..., 4, 4): row i is 4 * q * q_i
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of quaternions (normalised first), shape (..., 4) -> (..., 3, 3), float64."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(q.shape[:-1] + (3, 3))


def quat_from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Quaternions of rotations by ``angle_rad`` about ``axis`` (normalised here).

    Args:
        axis: Rotation axes, shape (..., 3); a zero axis gives the identity.
        angle_rad: Angles [rad], shape (...) broadcastable with ``axis[..., 0]``.

    Returns:
        Quaternions, shape (..., 4), float64.
    """
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle_rad, dtype=np.float64)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    unit = np.divide(axis, n, out=np.zeros_like(axis), where=n > 0)
    half = 0.5 * angle[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * unit], axis=-1)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply b first), shapes (..., 4), float64."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), shape (..., 4)."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_slerp(a: np.ndarray, b: np.ndarray, u: np.ndarray, shortest: bool = True) -> np.ndarray:
    """Spherical linear interpolation ``a (a^-1 b)^u``.

    ``u`` outside [0, 1] extrapolates along the same great circle (used by the Catmull-Rom
    pyramid). Exact at ``u = 0`` (returns ``a``) and ``u = 1`` (returns ``b`` or ``-b``).

    Args:
        a, b: Unit quaternions, shape (..., 4).
        u: Interpolation parameters, shape (...) broadcastable.
        shortest: Take the shorter arc (flip ``b`` when ``a . b < 0``). Pass False inside spline
            pyramids, where inputs are already sign-consistent and a flip would be a jump.

    Returns:
        Unit quaternions, shape (..., 4), float64.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)[..., None]
    if shortest:
        b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    rel = quat_multiply(quat_conjugate(a), b)  # a^-1 b
    vec = rel[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    theta = np.arctan2(s, rel[..., :1])  # half angle of rel, in [0, pi]
    axis = np.divide(vec, s, out=np.zeros_like(vec), where=s > 1e-15)
    powered = np.concatenate([np.cos(u * theta), np.sin(u * theta) * axis], axis=-1)
    out = quat_multiply(a, powered)
    # Keep the end points bit-exact.
    out = np.where(u == 0.0, a, out)
    out = np.where(u == 1.0, b, out)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def frames_from_normals(normals: np.ndarray) -> np.ndarray:
    """Right-handed orthonormal frames whose third column is the given normal.

    Args:
        normals: Unit normals, shape (N, 3).

    Returns:
        Rotation matrices ``[t1 t2 n]`` (columns), shape (N, 3, 3), float64, det = +1.
    """
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    # Helper axis: the world axis least aligned with n.
    helper = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([t1, t2, n], axis=2)


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas [m^2] of triangles, shape (T,), float64."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, shape (V, 3), float64 (outward for a CCW-outward mesh)."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)  # length = 2 * area
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, norm, out=np.tile([0.0, 1.0, 0.0], (len(v), 1)), where=norm > 0)


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume [m^3] of a closed, outward-oriented triangle mesh (divergence theorem)."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def orthonormalize(r: np.ndarray) -> np.ndarray:
    """Nearest proper rotations (SVD polar factor), shape (..., 3, 3), float64."""
    u, _, vt = np.linalg.svd(np.asarray(r, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def rot_about(pivot: np.ndarray, r: np.ndarray) -> np.ndarray:
    """4x4 transforms ``T(h) R T(-h)``: rotate by ``r`` about the point ``pivot``.

    Args:
        pivot: Pivot points [m], shape (..., 3).
        r: Rotation matrices, shape (..., 3, 3).

    Returns:
        Transforms, shape (..., 4, 4), float64.
    """
    pivot = np.asarray(pivot, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    shape = np.broadcast_shapes(pivot.shape[:-1], r.shape[:-2])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = pivot - np.einsum("...ij,...j->...i", r, pivot)
    out[..., 3, 3] = 1.0
    return out


def shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation taking direction ``a`` to direction ``b`` (both (3,), non-zero), (3, 3)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-12:  # opposite: half turn about any axis perpendicular to a
        axis = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)
