"""Simulated objects from any 3DGS PLY (INRIA layout): placed, scaled, rotated and filled.

``load_ply_object`` = ``ply_object_cloud`` (read, drop faint Gaussians, orient, scale, centre at the
origin) + ``object_from_cloud`` (move to the requested centre, fill the shell with interior
particles by ``fill_from_gaussians``). The outputs follow ``gaussians.objects.primitives``: ``(cloud, positions,
volumes, is_surface)`` with the Gaussians first, then the interior particles.

Transform, in this order (``gaussians.transform_cloud``: means, log-scales, quaternions composed as
``q' = q_R * q``, SH rotated band by band with ``gaussians.sh_rotation.rotate_sh``):

1. ``up_axis``: the file axis that points up is turned onto world +y (trained scenes in COLMAP /
   OpenCV coordinates are y-down: ``"-y"``; Blender exports are z-up: ``"+z"``).
2. ``rotation_deg``: xyz Euler angles [deg] in the world frame, x first, then y, then z
   (``R = Rz Ry Rx``; with y up, ry is the yaw, rx the pitch, rz the roll; ``euler_xyz_matrix``).
3. ``scale``: uniform; means scale about the centre, ``log(scale)`` is added to the log-scales.
4. Centre: the **bounding-box centre** of the kept means (after 1-3) is put at ``center_m``, so the
   object's half-height is half its box height (an object placed at ``y = half-height`` rests on
   the ground).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from gaussians.core.types import GaussianCloud
from gaussians.objects.primitives import euler_xyz_matrix

__all__ = ["UP_AXES", "ply_object_cloud", "object_from_cloud", "load_ply_object"]

logger = logging.getLogger(__name__)

#: ``up_axis`` -> the xyz Euler rotation [deg] that turns that file axis onto world +y.
UP_AXES = {"+y": (0.0, 0.0, 0.0), "-y": (180.0, 0.0, 0.0), "+z": (-90.0, 0.0, 0.0), "-z": (90.0, 0.0, 0.0),
           "+x": (0.0, 0.0, 90.0), "-x": (0.0, 0.0, -90.0)}


def ply_object_cloud(
    path: str | os.PathLike,
    scale: float = 1.0,
    rotation_deg=(0.0, 0.0, 0.0),
    up_axis: str = "+y",
    min_opacity: float = 0.05,
) -> GaussianCloud:
    """Read a Gaussian PLY as an object: keep opacity >= ``min_opacity``, orient, scale, centre.

    Args:
        path: INRIA-layout Gaussian PLY (``gaussians.read_ply``), any SH degree 0 to 3.
        scale: Uniform scale > 0 (file units -> metres; e.g. 0.05 makes a 4-unit scan 0.2 m wide).
        rotation_deg: xyz Euler angles [deg], applied after ``up_axis`` (module docstring).
        up_axis: File axis that becomes world +y, one of ``UP_AXES`` (``"+y"``: as stored).
        min_opacity: Gaussians below this opacity (floaters, fuzz) are dropped, in [0, 1).

    Returns:
        The kept Gaussians, transformed, with the bounding-box centre of their means at the origin
        (means [m] (N, 3) float32; log-scales + log(scale); quaternions and SH rotated).

    Raises:
        ValueError: naming the argument, for a missing file, a bad argument, or no Gaussian left.
    """
    from gaussians.avatars.ply_template import transform_cloud
    from gaussians.core.ply import read_ply

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path must be an existing Gaussian PLY file, got {path}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be > 0, got {scale}")
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis must be one of {', '.join(UP_AXES)}, got {up_axis!r}")
    if not 0.0 <= min_opacity < 1.0:
        raise ValueError(f"min_opacity must be in [0, 1), got {min_opacity}")
    rotation = euler_xyz_matrix(rotation_deg) @ euler_xyz_matrix(UP_AXES[up_axis])
    cloud = read_ply(path)
    kept = np.flatnonzero(cloud.opacities >= min_opacity)
    if kept.size == 0:
        raise ValueError(f"min_opacity must leave some Gaussians of {path}, got none of {len(cloud)} "
                         f"at min_opacity={min_opacity}")
    transform = np.eye(4)
    transform[:3, :3] = float(scale) * rotation
    out = transform_cloud(cloud.subset(kept), transform)
    centre = 0.5 * (out.means.min(axis=0).astype(np.float64) + out.means.max(axis=0))
    out.means = (out.means.astype(np.float64) - centre).astype(np.float32)
    logger.info("PLY object %s: %d of %d Gaussians (opacity >= %.3g), SH degree %d, scale %.4g, box %s m",
                path.name, len(out), len(cloud), min_opacity, out.sh_degree, scale,
                np.round(out.means.max(axis=0) - out.means.min(axis=0), 4).tolist())
    return out


def object_from_cloud(
    cloud: GaussianCloud,
    center_m,
    fill_spacing_m: float = 0.01,
    min_opacity: float = 0.0,
) -> tuple[GaussianCloud, np.ndarray, np.ndarray, np.ndarray]:
    """A solid object from a closed shell of Gaussians: moved so its bounding-box centre is at
    ``center_m`` and filled with interior particles (``fill_from_gaussians``).

    Args:
        cloud: The Gaussians [m] (e.g. from ``ply_object_cloud``).
        center_m: Where the bounding-box centre of the used means goes [m], 3 values.
        fill_spacing_m: Interior lattice spacing and volume cell size [m] > 0 (world-aligned cells).
        min_opacity: Gaussians below this opacity are not used (neither particles nor rendered).

    Returns:
        ``(cloud, positions, volumes, is_surface)``: the S used Gaussians (moved); particle positions
        [m] (S + M, 3) float32, the S Gaussian means first, then the M interior cell centres; rest
        volumes [m^3] (S + M,) float32; surface mask (S + M,) bool (True for the S Gaussians).
    """
    from gaussians.particles.gaussian_fill import fill_from_gaussians

    center = np.asarray(center_m, dtype=np.float64).reshape(-1)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center_m must be 3 finite values [m], got {center_m}")
    if not (np.isfinite(fill_spacing_m) and fill_spacing_m > 0):
        raise ValueError(f"fill_spacing_m must be > 0 [m], got {fill_spacing_m}")
    means = cloud.means.astype(np.float64)
    used = cloud.opacities >= min_opacity
    if not used.any():
        raise ValueError(f"cloud must have Gaussians with opacity >= min_opacity={min_opacity}, got none of {len(cloud)}")
    box_centre = 0.5 * (means[used].min(axis=0) + means[used].max(axis=0))
    moved = GaussianCloud((means + (center - box_centre)).astype(np.float32), cloud.log_scales, cloud.quats,
                          cloud.opacity_logits, cloud.sh)
    fill = fill_from_gaussians(moved, spacing_m=fill_spacing_m, min_opacity=min_opacity)
    surface = moved.subset(fill.used)
    positions = np.concatenate([surface.means, fill.interior]).astype(np.float32)
    is_surface = np.zeros(len(positions), bool)
    is_surface[: len(surface)] = True
    if len(fill.interior) == 0:
        logger.warning("object of %d Gaussians got no interior particles at %.4g m: the shell is open or the spacing "
                       "is too coarse for the object", len(surface), fill_spacing_m)
    return surface, positions, fill.volumes.astype(np.float32), is_surface


def load_ply_object(
    path: str | os.PathLike,
    center_m,
    scale: float = 1.0,
    rotation_deg=(0.0, 0.0, 0.0),
    fill_spacing_m: float = 0.01,
    min_opacity: float = 0.05,
    up_axis: str = "+y",
) -> tuple[GaussianCloud, np.ndarray, np.ndarray, np.ndarray]:
    """A 3DGS PLY as a simulated object (module docstring): read, transform, place, fill.

    Args:
        path: INRIA-layout Gaussian PLY.
        center_m: Where the bounding-box centre of the kept means goes [m], 3 values.
        scale: Uniform scale > 0 about that centre.
        rotation_deg: xyz Euler angles [deg] (x first, then y, then z), after ``up_axis``.
        fill_spacing_m: Interior lattice spacing and volume cell size [m] > 0.
        min_opacity: Gaussians below this opacity are dropped, in [0, 1).
        up_axis: File axis that becomes world +y, one of ``UP_AXES``.

    Returns:
        ``(cloud, positions (S + M, 3) float32, volumes (S + M,) float32, is_surface (S + M,) bool)``,
        see ``object_from_cloud``.
    """
    cloud = ply_object_cloud(path, scale=scale, rotation_deg=rotation_deg, up_axis=up_axis, min_opacity=min_opacity)
    return object_from_cloud(cloud, center_m, fill_spacing_m=fill_spacing_m, min_opacity=min_opacity)
