"""Per-frame Gaussian export: a run's deformed Gaussians as standard INRIA-layout 3DGS PLYs.

``export_frame(out, frame, scene, deformer, gaussians, what)`` writes ``OUT/ply/<name>/<frame:05d>.ply`` per
avatar (and per object with ``what="all"``): the frame's means, each covariance as scale + rotation
(its eigen-decomposition), the SH rotated with the Gaussian (``M``'s rotation, band by band:
``gaussians.core.sh_rotation.rotate_sh_each``), the opacity as its logit. Any 3DGS viewer or renderer
opens a frame unchanged and draws what the run drew (``tests/pipeline/test_export.py``).

``export_particles(out, frame, scene, x, v, stress)`` writes ``OUT/particles/<frame:05d>.ply``: every
simulated particle as a point with its velocity, label (body region or object, ``label_names`` in the
header's comments), kind (``PARTICLE_KINDS``), body and Kirchhoff stress norm [Pa], for debugging in any
point-cloud tool.

``export_cameras(out, frame, cameras)`` writes ``OUT/cameras/<frame:05d>.json``: the frame's render cameras
(name, size, intrinsics, world-to-camera), so a viewer (``pipeline.viewer``) can show where they were.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gaussians.core.geometry import quat_from_matrix
from gaussians.core.ply import write_ply
from gaussians.core.sh_rotation import rotate_sh_each
from gaussians.core.types import GaussianCloud

__all__ = ["PARTICLE_KINDS", "cloud_from_covariances", "export_cameras", "export_frame", "export_particles",
           "group_names", "particle_kinds"]

#: What a particle is, the ``kind`` attribute of ``export_particles``: its index in this tuple.
PARTICLE_KINDS = ("surface", "interior", "bone", "object")

#: Smallest standard deviation [m] written (a flat Gaussian's zero eigenvalue).
_MIN_SCALE_M = 1.0e-7


def cloud_from_covariances(means: np.ndarray, covariances: np.ndarray, sh: np.ndarray, opacities: np.ndarray,
                           sh_rotations: np.ndarray | None = None) -> GaussianCloud:
    """A ``GaussianCloud`` (the PLY's stored form) of Gaussians given by world covariances.

    Args:
        means: Centres [m], shape (N, 3).
        covariances: Covariances [m^2], shape (N, 3, 3), symmetric positive semi-definite.
        sh: SH coefficients in each Gaussian's rest frame, shape (N, K, 3).
        opacities: Opacity in (0, 1), shape (N,).
        sh_rotations: Per-Gaussian rotations rest -> world the SH are turned by, shape (N, 3, 3); None
            keeps them (already in the world frame).
    """
    cov = np.asarray(covariances, np.float64)
    cov = 0.5 * (cov + np.transpose(cov, (0, 2, 1)))
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    flip = np.linalg.det(eigenvectors) < 0
    eigenvectors[flip, :, 0] *= -1.0  # a proper rotation (the axis' sign does not change the Gaussian)
    scales = np.sqrt(np.maximum(eigenvalues, _MIN_SCALE_M**2))
    o = np.clip(np.asarray(opacities, np.float64), 1e-6, 1.0 - 1e-6)
    sh_world = sh if sh_rotations is None else rotate_sh_each(sh, sh_rotations)
    return GaussianCloud(
        means=np.ascontiguousarray(means, dtype=np.float32),
        log_scales=np.log(scales).astype(np.float32),
        quats=quat_from_matrix(eigenvectors).astype(np.float32),
        opacity_logits=np.log(o / (1.0 - o)).astype(np.float32),
        sh=np.ascontiguousarray(sh_world, dtype=np.float32),
    )


def group_names(scene) -> list[tuple[str, bool]]:
    """Per render group of ``scene``, ``(folder name, is an avatar)``: the avatar's name or the object's."""
    names, objects = [], iter(o.name for o in scene.objects)
    by_rig = {a.rig: a.name for a in scene.avatars}
    for g in scene.render_groups:
        if g.rig is not None and g.rig >= 0:
            names.append((by_rig.get(g.rig, f"avatar{g.rig}"), True))
        else:
            names.append((next(objects, f"object{len(names)}"), False))
    return names


def export_frame(out: Path, frame: int, scene, gaussians, what: str = "surface") -> list[Path]:
    """Write frame ``frame`` of the deformed Gaussians (``pipeline.deform.DeformedGaussians``) as one PLY per
    avatar (``what="surface"``) or per avatar and object (``"all"``); several groups of one body (e.g. a
    garment) go into the body's file. Returns the paths written."""
    if what not in ("surface", "all"):
        raise ValueError(f"render.export_ply.what must be 'surface' or 'all', got {what!r}")
    covariances = gaussians.covariances.numpy()
    rotations = gaussians.rotations.numpy()
    parts: dict[str, list] = {}
    start = 0
    for g, (name, is_avatar) in zip(scene.render_groups, group_names(scene)):
        n, k = len(g.particle_index), g.sh.shape[1]
        rows = slice(start, start + n)
        start += n
        if not is_avatar and what == "surface":
            continue
        parts.setdefault(name, []).append(cloud_from_covariances(
            gaussians.means[rows], covariances[rows], gaussians.sh[rows, :k], gaussians.opacities[rows], rotations[rows]))
    return [write_ply(Path(out) / "ply" / name / f"{frame:05d}.ply", GaussianCloud.concatenate(clouds))
            for name, clouds in parts.items()]  # one SH degree per file (lower ones zero-padded)


def particle_kinds(scene) -> np.ndarray:
    """Per particle of ``scene``, its index in ``PARTICLE_KINDS``, shape (P,), uint8: an avatar particle that
    carries a rendered Gaussian is ``surface``, one of its rig's bone particles ``bone``, any other avatar
    particle ``interior``; every particle no rig drives is ``object``."""
    kinds = np.full(len(scene.particles), PARTICLE_KINDS.index("object"), np.uint8)
    for rig in scene.rigs:
        kinds[rig.driven_particles] = PARTICLE_KINDS.index("interior")
    for g in scene.render_groups:
        if g.rig is not None and g.rig >= 0:
            kinds[g.particle_index] = PARTICLE_KINDS.index("surface")
    for rig in scene.rigs:
        kinds[rig.driven_particles[rig.bone_particles]] = PARTICLE_KINDS.index("bone")
    return kinds


def export_particles(out: Path, frame: int, scene, positions: np.ndarray, velocities: np.ndarray,
                     stress_norms: np.ndarray, kinds: np.ndarray | None = None) -> Path:
    """Write frame ``frame``'s particles as a binary point-cloud PLY ``out/particles/<frame:05d>.ply``
    (atomically): ``x y z`` [m], ``vx vy vz`` [m/s], ``label`` (index into the header comment
    ``label_names``, -1 none), ``kind`` (index into the comment ``kinds``), ``body``, ``stress`` (Kirchhoff
    stress norm [Pa]).

    Args:
        positions: Particle positions [m], shape (P, 3).
        velocities: Particle velocities [m/s], shape (P, 3).
        stress_norms: Kirchhoff stress norms [Pa] (``MPMSolver.stress_norms``), shape (P,).
        kinds: ``particle_kinds(scene)`` (computed when None; pass it to export many frames).
    """
    from plyfile import PlyData, PlyElement

    from gaussians.core.atomic import atomic_open

    ps = scene.particles
    n = len(ps)
    kinds = particle_kinds(scene) if kinds is None else kinds
    body = ps.bodies(len(scene.rigs))
    rows = np.empty(n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("vx", "f4"), ("vy", "f4"), ("vz", "f4"),
                              ("label", "i4"), ("kind", "u1"), ("body", "i4"), ("stress", "f4")])
    for name, column in zip(("x", "y", "z"), np.asarray(positions, np.float32).T):
        rows[name] = column
    for name, column in zip(("vx", "vy", "vz"), np.asarray(velocities, np.float32).T):
        rows[name] = column
    rows["label"], rows["kind"], rows["body"], rows["stress"] = ps.labels, kinds, body, stress_norms
    comments = [f"piavatar particles, frame {frame}", "label_names " + " ".join(name.replace(" ", "_") for name in ps.label_names or ("-",)),
                "kinds " + " ".join(PARTICLE_KINDS), "units m, m/s, Pa (stress: Kirchhoff stress norm)"]
    path = Path(out) / "particles" / f"{frame:05d}.ply"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        PlyData([PlyElement.describe(rows, "vertex")], text=False, comments=comments).write(f)
    return path


def export_cameras(out: Path, frame: int, cameras) -> Path:
    """Write frame ``frame``'s render cameras (``(name, render.Camera)`` pairs) as ``out/cameras/<frame:05d>.json``
    (atomically): per camera ``name``, ``width`` / ``height`` [px], ``fx`` / ``fy`` / ``cx`` / ``cy`` [px] and
    ``world_to_camera`` (4 x 4, OpenCV axes: x right, y down, z forward)."""
    import json

    from gaussians.core.atomic import atomic_open

    payload = {"frame": frame, "cameras": [
        {"name": name, "width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
         "world_to_camera": np.asarray(cam.world_to_camera, np.float64).tolist()} for name, cam in cameras]}
    path = Path(out) / "cameras" / f"{frame:05d}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w") as f:
        json.dump(payload, f, indent=1)
    return path
