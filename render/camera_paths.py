"""Camera placements over time: an orbit around a point and a smoothed follow camera.

Both build ``Camera.look_at`` cameras (OpenCV camera axes, world y-up unless ``up`` says otherwise).
``OrbitPath`` turns an orbit into one camera per frame (the azimuth advancing at a fixed rate);
``with_intrinsics`` replaces a camera's fov-derived intrinsics by given ``fx, fy, cx, cy``;
``framing_distance`` is how far from a centre a camera must stand to see a set of points.
"""

from __future__ import annotations

import math

import numpy as np

from .camera import Camera, _vec3

__all__ = ["orbit_camera", "OrbitPath", "FollowCamera", "with_intrinsics", "framing_distance", "auto_camera",
           "AUTO_DIRECTION"]

#: Scene-to-camera direction of automatic cameras: front right, above (a +z-facing avatar).
AUTO_DIRECTION = (0.9, 0.35, 1.0)


def _orbit_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit (up, front, side) for ``up``: front is world +z projected off ``up`` (world +x if parallel)."""
    n = float(np.linalg.norm(up))
    if n < 1e-9:
        raise ValueError(f"up must be non-zero, got {up.tolist()}")
    up = up / n
    for hint in ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)):
        front = np.asarray(hint) - np.dot(hint, up) * up
        if np.linalg.norm(front) > 1e-3:
            break
    front /= np.linalg.norm(front)
    return up, front, np.cross(up, front)


def orbit_camera(
    center,
    radius: float,
    azimuth_deg: float,
    elevation_deg: float,
    fov_deg: float = 45.0,
    width: int = 512,
    height: int = 512,
    up=(0.0, 1.0, 0.0),
) -> Camera:
    """A camera on a sphere around ``center``, looking at it.

    With the default y-up, azimuth 0 puts the camera on the +z side of ``center`` (in front of a
    +z-facing avatar) and azimuth 90 on the +x side; elevation 90 is straight above.

    Args:
        center: Orbit centre and look-at point [m], shape (3,).
        radius: Distance from ``center`` [m], > 0.
        azimuth_deg: Angle about ``up`` [deg].
        elevation_deg: Angle above the plane perpendicular to ``up`` [deg], in (-90, 90).
        fov_deg: Vertical field of view [deg].
        width, height: Image size [px].
        up: World up, shape (3,); the azimuth-0 direction is world +z with its ``up`` part removed
            (world +x when ``up`` is along z).
    """
    center = _vec3("center", center)
    radius = float(radius)
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f"radius must be a positive finite distance [m], got {radius!r}")
    if not (-90.0 < float(elevation_deg) < 90.0):
        raise ValueError(f"elevation_deg must be in (-90, 90), got {elevation_deg!r}")
    e_up, e_front, e_side = _orbit_basis(_vec3("up", up))
    az, el = math.radians(float(azimuth_deg)), math.radians(float(elevation_deg))
    direction = math.cos(el) * (math.cos(az) * e_front + math.sin(az) * e_side) + math.sin(el) * e_up
    return Camera.look_at(center + radius * direction, center, up=e_up, fov_deg=fov_deg, width=width, height=height)


class FollowCamera:
    """A camera that keeps a fixed world offset from a smoothed copy of a tracked point.

    Each ``update(point)`` moves the tracked point ``s`` towards ``point`` by exponential smoothing,
    ``s <- s + (1 - smoothing) (point - s)`` (the first update snaps ``s`` to ``point``), and returns
    a camera at ``s + offset`` looking at ``s + target_offset``. With ``follow_vertical=False``
    the vertical (``up``) part of ``s`` stays at its first value, so the camera does not bob.

    Args:
        offset: Camera position relative to the tracked point [m], shape (3,), e.g. ``(0, 0.6, 3)``.
        fov_deg: Vertical field of view [deg].
        width, height: Image size [px] (up to 1920x1080 or more).
        smoothing: Fraction of the old position kept per update, in [0, 1); 0 = no smoothing.
            The half-life is ``log(0.5) / log(smoothing)`` updates.
        target_offset: Look-at point relative to the tracked point [m], shape (3,).
        up: World up, shape (3,).
        follow_vertical: Whether the tracked point follows ``point`` along ``up``.
    """

    def __init__(
        self,
        offset,
        fov_deg: float = 45.0,
        width: int = 1280,
        height: int = 720,
        smoothing: float = 0.8,
        target_offset=(0.0, 0.0, 0.0),
        up=(0.0, 1.0, 0.0),
        follow_vertical: bool = True,
    ) -> None:
        self.offset = _vec3("offset", offset)
        self.target_offset = _vec3("target_offset", target_offset)
        up = _vec3("up", up)
        if np.linalg.norm(up) < 1e-9:
            raise ValueError(f"up must be non-zero, got {up.tolist()}")
        self.up = up / np.linalg.norm(up)
        smoothing = float(smoothing)
        if not (0.0 <= smoothing < 1.0):
            raise ValueError(f"smoothing must be in [0, 1), got {smoothing!r}")
        if np.linalg.norm(self.offset - self.target_offset) < 1e-9:
            raise ValueError("offset and target_offset must differ")
        self.smoothing = smoothing
        self.follow_vertical = bool(follow_vertical)
        self.fov_deg, self.width, self.height = fov_deg, width, height
        self.tracked: np.ndarray | None = None  #: the smoothed point [m], shape (3,), after an update
        self.camera(np.zeros(3))  # validate fov / size / up against the offset now

    def reset(self) -> None:
        """Forget the tracked point; the next ``update`` snaps to its argument."""
        self.tracked = None

    def camera(self, tracked) -> Camera:
        """The camera for tracked point ``tracked`` [m], shape (3,), without smoothing."""
        tracked = np.asarray(tracked, dtype=np.float64)
        return Camera.look_at(tracked + self.offset, tracked + self.target_offset, up=self.up,
                              fov_deg=self.fov_deg, width=self.width, height=self.height)

    def update(self, point) -> Camera:
        """Advance one frame towards ``point`` [m], shape (3,) (e.g. the avatar root); return the camera."""
        point = _vec3("point", point)
        if self.tracked is None:
            self.tracked = point.copy()
        else:
            new = self.tracked + (1.0 - self.smoothing) * (point - self.tracked)
            if not self.follow_vertical:
                new += np.dot(self.tracked - new, self.up) * self.up
            self.tracked = new
        return self.camera(self.tracked)


def with_intrinsics(camera: Camera, fx: float | None = None, fy: float | None = None, cx: float | None = None,
                    cy: float | None = None) -> Camera:
    """``camera`` with the given pinhole intrinsics [px] in place of its own (pose and size kept).

    A focal length given alone is used for both axes (square pixels); a missing principal point
    coordinate keeps the camera's (the image centre for ``look_at`` cameras). With all four None
    the camera is returned unchanged.
    """
    if fx is None and fy is None and cx is None and cy is None:
        return camera
    if fx is None and fy is None:
        fx, fy = camera.fx, camera.fy
    elif fx is None or fy is None:
        fx = fy = fx if fx is not None else fy
    return Camera.from_intrinsics(fx, fy, camera.cx if cx is None else cx, camera.cy if cy is None else cy,
                                  camera.width, camera.height, camera.world_to_camera)


def framing_distance(points, center, fov_deg: float = 45.0, width: int = 512, height: int = 512,
                     margin: float = 1.05, fx: float | None = None, fy: float | None = None,
                     cx: float | None = None, cy: float | None = None) -> float:
    """Distance [m] from ``center`` at which a camera looking at ``center`` sees all of ``points``.

    The sphere around ``center`` through the farthest point, scaled by ``margin``, must fit the
    narrowest half field of view: the fov's, or with intrinsics (as ``with_intrinsics``) the
    smaller of ``atan(min(cx, width - cx) / fx)`` and ``atan(min(cy, height - cy) / fy)``.

    Args:
        points: Points to see [m], shape (N, 3), N >= 1.
        center: Look-at point [m], shape (3,).
        fov_deg: Vertical field of view [deg] (when no intrinsics are given).
        width, height: Image size [px].
        margin: Scale of the framed sphere, > 0.
        fx, fy, cx, cy: Optional intrinsics [px].
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {p.shape}")
    if not margin > 0.0:
        raise ValueError(f"margin must be > 0, got {margin!r}")
    c = _vec3("center", center)
    base = Camera.look_at(c + np.array([0.0, 0.0, 1.0]), c, fov_deg=fov_deg, width=width, height=height)
    cam = with_intrinsics(base, fx, fy, cx, cy)
    half_x = math.atan(max(min(cam.cx, cam.width - cam.cx), 1e-6) / cam.fx)
    half_y = math.atan(max(min(cam.cy, cam.height - cam.cy), 1e-6) / cam.fy)
    radius = max(float(np.linalg.norm(p - c, axis=1).max()), 1e-3) * margin
    return radius / math.sin(min(half_x, half_y))


def auto_camera(points, width: int, height: int, fov_deg: float = 40.0, up=(0.0, 1.0, 0.0), target=None,
                fx=None, fy=None, cx=None, cy=None) -> Camera:
    """The automatic static camera: from ``AUTO_DIRECTION`` of the centre of ``points``' bounding box
    (shape (M, 3), [m]), at the ``framing_distance`` that sees them all (margin 1.05; with the
    intrinsics ``fx``..``cy`` if given, which the returned fov camera does not carry: apply
    ``with_intrinsics``), looking at that centre or at ``target``."""
    points = np.asarray(points, np.float64)
    centre = 0.5 * (points.min(0) + points.max(0))
    direction = np.asarray(AUTO_DIRECTION) / np.linalg.norm(AUTO_DIRECTION)
    view = dict(fov_deg=fov_deg, width=width, height=height)
    eye = centre + framing_distance(points, centre, margin=1.05, **view, fx=fx, fy=fy, cx=cx, cy=cy) * direction
    return Camera.look_at(eye, centre if target is None else target, up=up, **view)


class OrbitPath:
    """An orbit camera per frame: frame ``f`` is ``orbit_camera`` at azimuth
    ``azimuth_deg + azimuth_speed_dps * f * frame_dt`` (radius, elevation and centre fixed).

    Args:
        center: Orbit centre and look-at point [m], shape (3,).
        radius: Distance from ``center`` [m], > 0.
        azimuth_deg: Azimuth at frame 0 [deg] (0 = the +z side, 90 = the +x side for y-up).
        elevation_deg: Elevation [deg], in (-90, 90).
        azimuth_speed_dps: Azimuth rate [deg/s]; 0 = a fixed camera.
        frame_dt: Time between frames [s], > 0.
        fov_deg: Vertical field of view [deg].
        width, height: Image size [px].
        up: World up, shape (3,).
    """

    def __init__(self, center, radius: float, azimuth_deg: float = 0.0, elevation_deg: float = 15.0,
                 azimuth_speed_dps: float = 0.0, frame_dt: float = 1.0 / 30.0, fov_deg: float = 45.0,
                 width: int = 512, height: int = 512, up=(0.0, 1.0, 0.0)) -> None:
        frame_dt = float(frame_dt)
        if not (math.isfinite(frame_dt) and frame_dt > 0.0):
            raise ValueError(f"frame_dt must be a positive finite time [s], got {frame_dt!r}")
        speed = float(azimuth_speed_dps)
        if not math.isfinite(speed):
            raise ValueError(f"azimuth_speed_dps must be finite, got {azimuth_speed_dps!r}")
        self.center = _vec3("center", center)
        self.radius, self.azimuth_deg, self.elevation_deg = float(radius), float(azimuth_deg), float(elevation_deg)
        self.azimuth_speed_dps, self.frame_dt = speed, frame_dt
        self.fov_deg, self.width, self.height, self.up = fov_deg, width, height, _vec3("up", up)
        self.camera(0)  # validate radius / elevation / fov / size / up now

    def azimuth(self, frame: int) -> float:
        """Azimuth of frame ``frame`` [deg]."""
        return self.azimuth_deg + self.azimuth_speed_dps * frame * self.frame_dt

    def camera(self, frame: int) -> Camera:
        """The camera of frame ``frame`` (0-based)."""
        return orbit_camera(self.center, self.radius, self.azimuth(frame), self.elevation_deg, self.fov_deg,
                            self.width, self.height, self.up)
