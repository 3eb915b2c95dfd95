"""Point queries against a triangle mesh with Warp: unsigned distance and inside/outside.

The inside test uses the (fast, dipole-approximated) generalised winding number, which is robust to
small holes and to extra closed parts (eyes, mouth) in the mesh. Imported lazily (it imports
``warp`` and defines kernels; nothing is compiled until the first query).
"""

from __future__ import annotations

import numpy as np
import warp as wp

__all__ = ["MeshQuery"]


@wp.kernel
def _unsigned_distance_kernel(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    dist: wp.array(dtype=float),
):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if q.result:
        dist[i] = wp.length(wp.mesh_eval_position(mesh, q.face, q.u, q.v) - p)
    else:
        dist[i] = max_dist


@wp.kernel
def _closest_point_kernel(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    face: wp.array(dtype=wp.int32),
    barycentric: wp.array(dtype=wp.vec3),
    dist: wp.array(dtype=float),
):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if q.result:
        face[i] = q.face
        barycentric[i] = wp.vec3(q.u, q.v, 1.0 - q.u - q.v)
        dist[i] = wp.length(wp.mesh_eval_position(mesh, q.face, q.u, q.v) - p)
    else:
        face[i] = -1
        barycentric[i] = wp.vec3(0.0, 0.0, 0.0)
        dist[i] = max_dist


@wp.kernel
def _winding_inside_kernel(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    accuracy: float,
    inside: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    q = wp.mesh_query_point_sign_winding_number(mesh, points[i], 1.0e6, accuracy, 0.5)
    inside[i] = wp.where(q.result and q.sign < 0.0, 1, 0)


class MeshQuery:
    """Distance and inside queries on one triangle mesh.

    Args:
        vertices: Mesh vertices [m], shape (V, 3).
        faces: Triangles, shape (T, 3), integer.
        device: Warp device (``None`` = Warp's default device).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, device=None):
        self.device = wp.get_device(device)
        self._points = wp.array(np.asarray(vertices, np.float32), dtype=wp.vec3, device=self.device)
        self._indices = wp.array(np.asarray(faces, np.int32).ravel(), dtype=wp.int32, device=self.device)
        self.mesh = wp.Mesh(points=self._points, indices=self._indices, support_winding_number=True)

    def _pts(self, points: np.ndarray):
        return wp.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)

    def unsigned_distance(self, points: np.ndarray, max_dist: float = 1.0e6) -> np.ndarray:
        """Distance [m] from each point to the surface, capped at ``max_dist``; shape (P,), float32."""
        n = len(points)
        if n == 0:
            return np.zeros(0, np.float32)
        out = wp.empty(n, dtype=float, device=self.device)
        wp.launch(_unsigned_distance_kernel, dim=n, inputs=[self.mesh.id, self._pts(points), float(max_dist)], outputs=[out], device=self.device)
        return out.numpy()

    def closest_points(self, points: np.ndarray, max_dist: float = 1.0e6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest surface point of each point.

        Returns:
            ``(face, barycentric, distance)``: triangle index (P,) int32 (-1 where nothing is
            within ``max_dist``), barycentric weights of that triangle's three vertices (in face
            order) (P, 3) float32, and the distance [m] (P,) float32.
        """
        n = len(points)
        face = wp.empty(n, dtype=wp.int32, device=self.device)
        bary = wp.empty(n, dtype=wp.vec3, device=self.device)
        dist = wp.empty(n, dtype=float, device=self.device)
        if n:
            wp.launch(_closest_point_kernel, dim=n, inputs=[self.mesh.id, self._pts(points), float(max_dist)],
                      outputs=[face, bary, dist], device=self.device)
        return face.numpy(), bary.numpy().reshape(-1, 3), dist.numpy()

    def winding_inside(self, points: np.ndarray, accuracy: float = 2.0) -> np.ndarray:
        """Inside mask (winding number > 0.5) for every point, shape (P,), bool."""
        n = len(points)
        if n == 0:
            return np.zeros(0, bool)
        out = wp.empty(n, dtype=wp.int32, device=self.device)
        wp.launch(_winding_inside_kernel, dim=n, inputs=[self.mesh.id, self._pts(points), float(accuracy)], outputs=[out], device=self.device)
        return out.numpy().astype(bool)

    def inside(self, points: np.ndarray, band: float) -> np.ndarray:
        """Inside mask, computing the winding number only where needed.

        Points closer than ``band`` [m] to the surface get their own winding query. The others are
        grouped into voxels of diagonal < ``band``: the segment from such a point to any point of
        its voxel cannot cross the surface, so one query per voxel decides them all.

        Args:
            points: Query points [m], shape (P, 3).
            band: Width of the band [m] queried point by point (e.g. 3 lattice spacings).

        Returns:
            Inside mask, shape (P,), bool.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(points), bool)
        if len(points) == 0:
            return out
        d = self.unsigned_distance(points, max_dist=band)
        near = d < band
        out[near] = self.winding_inside(points[near])
        far = np.flatnonzero(~near)
        if far.size:
            h = 0.99 * band / np.sqrt(3.0)
            keys = np.floor((points[far] - points[far].min(axis=0)) / h).astype(np.int64)
            _, rep, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
            out[far] = self.winding_inside(points[far[rep]])[inv.ravel()]
        return out
