"""Stage 0 for trained avatars: an automatic template fit, cached, with its report and preview.

``fitted_template(ply, options)`` returns the ``gaussians.Template`` (Anny ``cmu_mb`` rig in its
rest pose, the fitted canonical pose, the mesh in that pose) and the PLY -> canonical transform,
from ``CACHE/template-<key>/`` when that fit was made before: the key hashes the PLY's bytes, the
fit options, a given transform and the fitting code, so a changed ``sim.dx_m`` does not refit.

``write_fit_outputs(dir, ...)`` writes ``template.npz`` (the documented template format, with
``canonical_pose``), ``fit_report.json`` and ``fit_preview.png`` (front and side views: the splat,
and the fitted mesh drawn as small shaded Gaussians), each atomically.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ._io import write_atomic

log = logging.getLogger(__name__)

__all__ = ["fit_options", "template_cache_key", "fitted_template", "write_fit_outputs", "fit_preview"]

_REPO = Path(__file__).resolve().parents[1]
_FIT_CODE = ("avatars/template_fit.py", "avatars/canonical_pose.py", "avatars/splat_frame.py", "avatars/ply_template.py",
             "avatars/anny.py")


def fit_options(avatar_config, device: str | None = None):
    """``gaussians.FitOptions`` from an ``AvatarConfig`` (``fit_pose_hint``, ``fit_up``, ``fit_device``)."""
    from gaussians.avatars.template_fit import FitOptions

    return FitOptions(pose_hint=avatar_config.fit_pose_hint, up=avatar_config.fit_up,
                      device=device or avatar_config.fit_device)


def template_cache_key(ply_path: str | os.PathLike, options, transform=None) -> str:
    """16 hex digits of the PLY bytes, the options, the transform and the fitting code."""
    h = hashlib.sha256()
    h.update(Path(ply_path).read_bytes())
    h.update(json.dumps(asdict(options), sort_keys=True).encode())
    h.update(json.dumps(None if transform is None else np.asarray(transform, np.float64).round(9).tolist()).encode())
    for name in _FIT_CODE:
        h.update((_REPO / "gaussians" / name).read_bytes())
    return h.hexdigest()[:16]


def _json_ready(value):
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if np.isfinite(v) else str(v)
    if isinstance(value, np.integer):
        return int(value)
    return value


def fitted_template(ply_path: str | os.PathLike, options=None, transform=None, cache_dir: str | os.PathLike | None = None,
                    progress: bool = False):
    """``(template, ply_to_canonical 4x4, report)`` for a trained PLY: fitted, or from the cache (the
    report's ``cache_entry`` then names the folder holding the three output files).

    Raises:
        ValueError: from reading the PLY, ``NotAHumanError`` and ``FitError`` (their messages name the
            file, the numbers and the options to change).
    """
    import gaussians
    from gaussians.avatars.template_fit import FitOptions, fit_template

    ply_path = Path(ply_path)
    options = options or FitOptions()
    entry = None
    if cache_dir is not None:
        entry = Path(cache_dir) / f"template-{template_cache_key(ply_path, options, transform)}"
        tpl, rep = entry / "template.npz", entry / "fit_report.json"
        if tpl.is_file() and rep.is_file():
            try:
                report = json.loads(rep.read_text())
                log.info("template fit cache hit: %s (pose %s)", entry, report.get("pose_hypothesis"))
                report["cache_entry"] = str(entry)
                return gaussians.read_template(tpl), np.asarray(report["ply_to_canonical"], np.float64), report
            except (OSError, ValueError, KeyError) as e:
                log.warning("template fit cache entry %s unreadable (%s); fitting again", entry, e)
    cloud = gaussians.read_ply(ply_path)
    fit = fit_template(cloud, options, transform=transform, where=str(ply_path), progress=progress)
    report = dict(fit.report, ply_to_canonical=fit.transform.tolist(), options=asdict(options))
    if entry is not None:
        write_fit_outputs(entry, fit.template, report, cloud=cloud)
        report["cache_entry"] = str(entry)
    return fit.template, fit.transform, report


def write_fit_outputs(out_dir: str | os.PathLike, template, report: dict, cloud=None) -> Path:
    """Write ``template.npz``, ``fit_report.json`` and (with ``cloud``, the PLY's Gaussians) ``fit_preview.png``."""
    import gaussians

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gaussians.write_template(out / "template.npz", template)
    write_atomic(out / "fit_report.json", json.dumps(_json_ready(report), indent=2))
    if cloud is not None:
        from render import write_png

        canon = gaussians.transform_cloud(cloud, np.asarray(report["ply_to_canonical"], np.float64))
        write_png(out / "fit_preview.png", fit_preview(canon, template))
    return out


def _mesh_gaussians(vertices: np.ndarray, faces: np.ndarray):
    """The mesh drawn as Gaussians: one per triangle, flat in its plane, grey shaded by a head light."""
    from gaussians import frames_from_normals, triangle_areas

    v = vertices.astype(np.float64)
    tri = v[faces]
    centers = tri.mean(axis=1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    r = frames_from_normals(n)  # columns: tangent, bitangent, normal
    s = np.sqrt(np.maximum(triangle_areas(v, faces), 1e-12) / np.pi)
    scales = np.stack([s, s, 0.05 * s], axis=1)
    cov = np.einsum("nij,nj,nkj->nik", r, scales ** 2, r)
    light = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])
    shade = 0.25 + 0.7 * np.clip(np.abs(n @ light), 0.0, 1.0)
    colors = np.repeat(shade[:, None], 3, axis=1) * np.array([0.85, 0.8, 0.75])
    return centers.astype(np.float32), cov.astype(np.float32), colors.astype(np.float32), np.full(len(centers), 0.98, np.float32)


def fit_preview(canonical_cloud, template, size: int = 384) -> np.ndarray:
    """(size*2, size*2, 3) uint8: top row the splat, bottom row the fitted mesh; left front (+z), right side (+x)."""
    from render import Camera, colors_from_sh, framing_distance, rasterize

    means = canonical_cloud.means.astype(np.float64)
    keep = canonical_cloud.opacities > 0.05
    pts = np.concatenate([template.vertices.astype(np.float64), means[keep]])
    lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
    center = 0.5 * (lo + hi)
    dist = framing_distance(np.array([lo, hi]), center, fov_deg=40.0, width=size, height=size)
    mesh = _mesh_gaussians(template.vertices, template.faces)
    rows = []
    for layer in ("splat", "mesh"):
        row = []
        for direction in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
            cam = Camera.look_at(center + dist * direction, center, fov_deg=40.0, width=size, height=size)
            if layer == "splat":
                c = canonical_cloud
                img = rasterize(c.means, c.covariances(), colors_from_sh(c.sh, c.means, cam.position), c.opacities, cam,
                                device="cpu").rgb
            else:
                img = rasterize(*mesh, cam, device="cpu").rgb
            row.append(np.clip(np.asarray(img) * 255.0 + 0.5, 0, 255).astype(np.uint8))
        rows.append(np.concatenate(row, axis=1))
    return np.concatenate(rows, axis=0)
