"""Render a 3DGS PLY file (INRIA layout) to a PNG with the standard 3DGS conventions.

World units as stored; vertical field of view; pixel centres at ``i + 0.5``; colour
``max(0, 0.5 + SH(view direction))`` with all stored SH bands; opacity ``sigmoid(logit)``; scales
``exp(log_scale)``; quaternions normalised (``gaussians.read_ply`` + ``GaussianCloud``).

Default view (``up=None`` / ``eye=None`` / ``target=None``) frames the 2nd-98th percentile box of the
means (outliers do not shrink the object) and guesses the world convention from where the cloud sits:

* far from the origin (box centre farther than twice the box half-diagonal): a trained scene in
  COLMAP / OpenCV world coordinates (y down, cameras looking along +z) -> up ``(0, -1, 0)``, camera on
  the -z side looking along +z, slightly from above (e.g. ``udon_sh3.ply``, upright that way);
* near the origin: this project's y-up convention (avatars, objects) -> up ``(0, 1, 0)``, camera in
  front (+z side) and slightly above.

This is a heuristic: a y-up scene far from the origin, or a y-down one near it, needs ``up``.

Any of ``eye``, ``target``, ``up`` given explicitly overrides the guess.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Camera, _vec3, frame_points
from .image import write_png
from .rasterize import RenderOutput, rasterize
from .sh import colors_from_sh

__all__ = ["PlyRender", "default_view", "render_ply"]

logger = logging.getLogger(__name__)

#: Percentiles of the means framed by the default view.
FRAME_PERCENTILES = (2.0, 98.0)


@dataclass(frozen=True, eq=False)
class PlyRender:
    """What ``render_ply`` rendered.

    Attributes:
        png: The PNG written.
        camera: The camera used.
        up: The world up used, shape (3,), float64 (unit).
        output: The frame (rgb, alpha, depth).
        num_gaussians: Gaussians in the file.
    """

    png: Path
    camera: Camera
    up: np.ndarray
    output: RenderOutput
    num_gaussians: int


def default_view(means, eye=None, target=None, up=None, fov_deg: float = 45.0, width: int = 1280,
                 height: int = 720, margin: float = 1.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The default ``(eye, target, up)`` [m] for a cloud (see the module docstring); given ones are kept.

    Args:
        means: Gaussian centres [m], shape (N, 3), N >= 1.
        eye, target, up: Explicit choices, shape (3,), or None to derive.
        fov_deg: Vertical field of view [deg] (sets the framing distance).
        width, height: Image size [px].
        margin: Scale of the framed sphere (the percentile box's circumsphere), > 0.

    Returns:
        ``(eye, target, up)``, each shape (3,), float64; ``up`` unit.
    """
    p = np.asarray(means, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise ValueError(f"means must have shape (N, 3) with N >= 1, got {p.shape}")
    lo, hi = np.percentile(p, FRAME_PERCENTILES, axis=0)
    centre = 0.5 * (lo + hi)
    half_diagonal = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    far = float(np.linalg.norm(centre)) > 2.0 * half_diagonal
    if up is None:
        up = (0.0, -1.0, 0.0) if far else (0.0, 1.0, 0.0)
    up = _vec3("up", up)
    if np.linalg.norm(up) < 1e-9:
        raise ValueError(f"up must be non-zero, got {up.tolist()}")
    up = up / np.linalg.norm(up)
    target = centre if target is None else _vec3("target", target)
    if eye is not None:
        return _vec3("eye", eye), target, up
    direction = np.array([0.0, 0.0, -1.0 if far else 1.0]) + 0.3 * up
    direction = direction / np.linalg.norm(direction)
    if abs(float(direction @ up)) > 0.95:  # looking along up: tilt towards a perpendicular
        side = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 0.0, 1.0])
        direction = direction + side / np.linalg.norm(side)
        direction /= np.linalg.norm(direction)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    framing = frame_points(corners + (target - centre), fov_deg=fov_deg, width=width, height=height,
                           direction=direction, margin=margin, up=up)
    return framing.position.astype(np.float64), target, up


def render_ply(
    path: str | os.PathLike,
    out_png: str | os.PathLike,
    width: int = 1280,
    height: int = 720,
    fov_deg: float = 45.0,
    eye=None,
    target=None,
    up=None,
    background=(1.0, 1.0, 1.0),
    antialiased: bool = False,
    device=None,
) -> PlyRender:
    """Render the Gaussians of an INRIA-layout PLY to a PNG (written atomically).

    Args:
        path: The PLY (``gaussians.read_ply`` layout, SH degree 0-3).
        out_png: Output PNG; its folder is created if missing.
        width, height: Image size [px].
        fov_deg: Vertical field of view [deg].
        eye: Camera centre [m], shape (3,); None = framed default (module docstring).
        target: Look-at point [m], shape (3,); None = centre of the 2-98 percentile box.
        up: World up on screen, shape (3,); None = guessed: (0, -1, 0) for a trained scene far from
            the origin (such as ``udon_sh3.ply``), else (0, 1, 0).
        background: RGB in [0, 1], shape (3,).
        antialiased: As in ``rasterize``.
        device: Warp device; None = auto.

    Returns:
        A ``PlyRender`` (the PNG path, the camera, the up used, the frame).
    """
    from gaussians import read_ply  # noqa: PLC0415  (plyfile is imported inside)

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path must be an existing PLY file, got {path}")
    cloud = read_ply(path)
    if len(cloud) == 0:
        raise ValueError(f"{path} must hold at least one Gaussian, got 0")
    eye, target, up = default_view(cloud.means, eye, target, up, fov_deg, width, height)
    camera = Camera.look_at(eye, target, up=up, fov_deg=fov_deg, width=width, height=height)
    colors = colors_from_sh(cloud.sh, cloud.means, camera.position)
    out = rasterize(cloud.means, cloud.covariances(), colors, cloud.opacities, camera, background=background,
                    device=device, antialiased=antialiased)
    png = write_png(out_png, out.rgb)
    logger.info("%s: %d Gaussians (SH degree %d), eye %s, target %s, up %s, %.0f%% of pixels covered",
                path.name, len(cloud), cloud.sh_degree, np.round(eye, 3).tolist(), np.round(target, 3).tolist(),
                np.round(up, 3).tolist(), 100.0 * float((out.alpha > 0.5).mean()))
    return PlyRender(png, camera, up, out, len(cloud))
