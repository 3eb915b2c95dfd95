"""Pinhole camera in the OpenCV convention.

Camera space: x right, y down, z forward (into the scene) [m]. Pixel ``(u, v)`` coordinates put the
centre of pixel index ``i`` at ``i + 0.5``; pixel ``i`` covers ``[i, i + 1)``. The world is y-up [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Camera", "frame_points"]


def _vec3(name: str, value) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return v


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera.

    Attributes:
        width: Image width [px], > 0.
        height: Image height [px], > 0.
        fx: Horizontal focal length [px].
        fy: Vertical focal length [px].
        cx: Principal point x [px] (``width / 2`` for a centred camera).
        cy: Principal point y [px].
        world_to_camera: Rigid world-to-camera transform, shape (4, 4), float32; acts on column
            vectors, ``x_cam = T @ [x_world, 1]``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_to_camera: np.ndarray

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("fx", "fy"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive finite focal length [px], got {value!r}")
            object.__setattr__(self, name, value)
        for name in ("cx", "cy"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)
        t = np.asarray(self.world_to_camera, dtype=np.float32)
        if t.shape != (4, 4):
            raise ValueError(f"world_to_camera must have shape (4, 4), got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("world_to_camera must be finite")
        t = t.copy()
        t.setflags(write=False)
        object.__setattr__(self, "world_to_camera", t)

    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 1.0, 0.0),
        fov_deg: float = 45.0,
        width: int = 512,
        height: int = 512,
    ) -> "Camera":
        """A centred camera at ``eye`` [m] looking at ``target`` [m] with world ``up`` on screen up.

        Args:
            eye: Camera centre [m], shape (3,).
            target: Point at the image centre [m], shape (3,).
            up: World direction that appears upwards on screen, shape (3,); y-up by default.
            fov_deg: Vertical field of view [deg], in (0, 180).
            width: Image width [px].
            height: Image height [px].
        """
        eye = _vec3("eye", eye)
        target = _vec3("target", target)
        up = _vec3("up", up)
        if not (0.0 < float(fov_deg) < 180.0):
            raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg!r}")
        forward = target - eye
        if np.linalg.norm(forward) < 1e-9:
            raise ValueError("eye and target must differ")
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-6 * max(np.linalg.norm(up), 1e-30):
            raise ValueError(f"up {up.tolist()} must not be parallel to the view direction {forward.tolist()}")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])  # rows: camera axes in world coordinates
        world_to_camera = np.eye(4)
        world_to_camera[:3, :3] = rotation
        world_to_camera[:3, 3] = -rotation @ eye
        focal = 0.5 * height / math.tan(math.radians(fov_deg) / 2.0)
        return cls(width, height, focal, focal, width / 2.0, height / 2.0, world_to_camera.astype(np.float32))

    @classmethod
    def from_intrinsics(cls, fx, fy, cx, cy, width: int, height: int, world_to_camera) -> "Camera":
        """A camera from pinhole intrinsics and a rigid world-to-camera pose (e.g. COLMAP / OpenCV).

        Args:
            fx, fy: Focal lengths [px], > 0.
            cx, cy: Principal point [px], in the ``i + 0.5`` pixel-centre convention.
            width, height: Image size [px].
            world_to_camera: Rigid transform, shape (4, 4) or (3, 4); its rotation must be
                orthonormal with determinant +1 (to 1e-4), a 4x4's last row ``(0, 0, 0, 1)``.
        """
        t = np.asarray(world_to_camera, dtype=np.float64)
        if t.shape == (3, 4):
            t = np.vstack([t, [0.0, 0.0, 0.0, 1.0]])
        if t.shape != (4, 4):
            raise ValueError(f"world_to_camera must have shape (4, 4) or (3, 4), got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("world_to_camera must be finite")
        r = t[:3, :3]
        ortho = float(np.abs(r @ r.T - np.eye(3)).max())
        if ortho > 1e-4 or np.linalg.det(r) < 0.0 or not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
            raise ValueError(
                f"world_to_camera must be rigid (orthonormal rotation, det +1, last row 0 0 0 1), "
                f"got |R R^T - I| = {ortho:.2e}, det {np.linalg.det(r):.4f}, last row {t[3].tolist()}"
            )
        return cls(width, height, fx, fy, cx, cy, t.astype(np.float32))

    @property
    def rotation(self) -> np.ndarray:
        """World-to-camera rotation, shape (3, 3), float32."""
        return self.world_to_camera[:3, :3]

    @property
    def position(self) -> np.ndarray:
        """Camera centre in the world [m], shape (3,), float32."""
        r = self.world_to_camera[:3, :3].astype(np.float64)
        t = self.world_to_camera[:3, 3].astype(np.float64)
        return (-r.T @ t).astype(np.float32)

    @property
    def tan_half_fov(self) -> tuple[float, float]:
        """``(tan(fov_x / 2), tan(fov_y / 2))`` of a centred camera."""
        return 0.5 * self.width / self.fx, 0.5 * self.height / self.fy

    def to_camera(self, points) -> np.ndarray:
        """World points [m], shape (N, 3) -> camera-space points [m], shape (N, 3), float64."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        t = self.world_to_camera.astype(np.float64)
        return p @ t[:3, :3].T + t[:3, 3]

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to pixels.

        Args:
            points: World points [m], shape (N, 3).

        Returns:
            ``(uv, depth)``: pixel coordinates [px], shape (N, 2), float32 (pixel centres at
            ``i + 0.5``), and camera depth z [m], shape (N,), float32. Points with ``z <= 0`` get
            meaningless ``uv``.
        """
        p = self.to_camera(points)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p[:, 0] / z + self.cx
            v = self.fy * p[:, 1] / z + self.cy
        return np.stack([u, v], axis=1).astype(np.float32), z.astype(np.float32)


def frame_points(
    points,
    fov_deg: float = 45.0,
    width: int = 512,
    height: int = 512,
    direction=(0.0, 0.3, 1.0),
    margin: float = 1.1,
    up=(0.0, 1.0, 0.0),
) -> Camera:
    """A look-at camera that sees all of ``points``.

    The camera looks at the centre of the points' bounding box from ``direction`` (pointing from
    the scene towards the camera; the default is in front of a +z-facing avatar, slightly above),
    far enough that the bounding sphere, enlarged by ``margin``, fits both fields of view.

    Args:
        points: Points to frame [m], shape (N, 3), N >= 1.
        fov_deg: Vertical field of view [deg].
        width: Image width [px].
        height: Image height [px].
        direction: Scene-to-camera direction, shape (3,), need not be unit.
        margin: Scale of the framed sphere, >= 1 leaves a border.
        up: World up, shape (3,).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points must be finite")
    if not margin > 0.0:
        raise ValueError(f"margin must be > 0, got {margin!r}")
    d = _vec3("direction", direction)
    if np.linalg.norm(d) < 1e-9:
        raise ValueError("direction must be non-zero")
    d /= np.linalg.norm(d)
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(float(np.linalg.norm(p - centre, axis=1).max()), 1e-3) * margin
    half_fov_y = math.radians(fov_deg) / 2.0
    half_fov_x = math.atan(math.tan(half_fov_y) * width / height)
    distance = radius / math.sin(min(half_fov_x, half_fov_y))
    return Camera.look_at(centre + distance * d, centre, up=up, fov_deg=fov_deg, width=width, height=height)
