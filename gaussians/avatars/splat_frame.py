"""Frame, unit and plausibility of a human Gaussian splat, from the Gaussians alone (NumPy).

Trained avatars come y up, y down (camera-space trainers), z up (SMPL-X world fits), in metres,
centimetres or millimetres. ``detect_frame`` finds the map into our world (metres, y up, feet on
``y = 0``, facing +z, the avatar's left at +x) from the opacity-weighted centres:

1. **Up axis**: the body is thinnest front to back (the principal axis of smallest variance); in
   the frontal plane, up is the line across which the cloud is mirror-symmetric (left-right), found
   by reflecting a subsample over 60 directions. Axes within 15 deg of a coordinate axis are snapped
   to it. (The largest variance alone fails: in a star or T pose the arm span matches the height.)
2. **Up sign**: the feet end is the wider one. The lateral spread (10-90 % range along the second
   principal axis) of the lowest 6 % of the height is compared with the highest 6 % (the head).
3. **Facing**: the smallest principal axis is front-back; the toes point forward, so the feet slice
   lies ahead of the shins (12-22 % of the height) along it.
4. **Unit**: the power of ten (m, cm, mm) that puts the height in 1.2-2.3 m; otherwise the cloud is
   scaled to 1.7 m and the unit reported as ``"unknown"``.
5. **Origin**: feet (0.2 % height quantile) on ``y = 0``, the median of the hip band (45-60 % of the
   height) above ``x = z = 0``.

Isolated floaters (``dense_mask``) are left out first. Up and facing come with confidences (log ratios, metres) so a fit can try the other sign when low.
``check_humanlike`` refuses clouds whose proportions no standing human has (objects, scenes), naming
the numbers and the options that override (``--up``, ``avatar.ply_transform``, ``avatar.template``).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["SplatFrame", "NotAHumanError", "detect_frame", "check_humanlike", "dense_mask", "UP_CHOICES", "axis_rotation"]

logger = logging.getLogger(__name__)

#: Allowed values of the ``up`` option.
UP_CHOICES = ("auto", "+x", "-x", "+y", "-y", "+z", "-z")

_UNITS = (("m", 1.0), ("cm", 0.01), ("mm", 0.001))
_HEIGHT_RANGE_M = (1.2, 2.3)
_SNAP_DEG = 15.0


class NotAHumanError(ValueError):
    """The cloud does not look like one standing human (the message has the numbers and the remedies)."""


@dataclass(frozen=True)
class SplatFrame:
    """The detected map ``x_world = scale * rotation @ x_ply + translation``.

    Attributes:
        rotation: Proper rotation (3, 3), float64, PLY axes -> world axes.
        scale: Uniform scale to metres.
        translation: [m], shape (3,), float64.
        up: The PLY axis that becomes world +y: ``"+y"``, ``"-z"``, ... or ``"pca"`` (no axis within 15 deg).
        forward: The PLY axis that becomes world +z (same labels).
        unit: ``"m"``, ``"cm"``, ``"mm"``, ``"unknown"`` (scaled to 1.7 m) or ``"given"`` (transform given).
        height_m: Height after scaling [m].
        up_confidence: log(feet spread / head spread); > 0.3 is clear.
        facing_confidence: Toe lead of the feet slice over the shins [m]; > 0.02 is clear.
    """

    rotation: np.ndarray
    scale: float
    translation: np.ndarray
    up: str
    forward: str
    unit: str
    height_m: float
    up_confidence: float
    facing_confidence: float

    @property
    def transform(self) -> np.ndarray:
        """The map as a 4x4 matrix (float64)."""
        t = np.eye(4)
        t[:3, :3] = self.scale * self.rotation
        t[:3, 3] = self.translation
        return t

    def report(self) -> dict:
        """JSON-ready summary."""
        d = asdict(self)
        d["rotation"] = np.round(self.rotation, 6).tolist()
        d["translation"] = np.round(self.translation, 6).tolist()
        return d


def _label(axis: np.ndarray) -> str:
    i = int(np.argmax(np.abs(axis)))
    if np.degrees(np.arccos(min(1.0, abs(float(axis[i]))))) > _SNAP_DEG:
        return "pca"
    return ("+" if axis[i] > 0 else "-") + "xyz"[i]


def _snap(axis: np.ndarray) -> np.ndarray:
    i = int(np.argmax(np.abs(axis)))
    if np.degrees(np.arccos(min(1.0, abs(float(axis[i]))))) > _SNAP_DEG:
        return axis / np.linalg.norm(axis)
    out = np.zeros(3)
    out[i] = np.sign(axis[i])
    return out


def axis_rotation(up: str, forward: str = "auto") -> np.ndarray:
    """Rotation (3, 3) taking PLY axis ``up`` to world +y and ``forward`` (or the axis after ``up`` in x, y, z) to +z."""
    def vec(label: str) -> np.ndarray:
        v = np.zeros(3)
        v["xyz".index(label[1])] = 1.0 if label[0] == "+" else -1.0
        return v

    u = vec(up)
    if forward == "auto":
        f = np.roll(np.abs(u), 1)  # x -> y, y -> z, z -> x: perpendicular to up
    else:
        f = vec(forward)
    if abs(float(u @ f)) > 1e-9:
        raise ValueError(f"forward axis {forward!r} must be perpendicular to up {up!r}")
    return np.stack([np.cross(u, f), u, f])


def _weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    order = np.argsort(values)
    cw = np.cumsum(weights[order])
    return float(values[order][min(len(values) - 1, int(np.searchsorted(cw, q * cw[-1])))])


def dense_mask(points: np.ndarray, k: int = 8, factor: float = 3.0) -> np.ndarray:
    """True for points in the dense body, False for isolated floaters, shape (N,).

    A point is isolated when the distance to its ``k``-th neighbour exceeds ``factor`` times the
    median of that distance (trained splats' floaters lie centimetres to metres apart, the body's
    Gaussians millimetres).
    """
    from scipy.spatial import cKDTree

    x = np.asarray(points, np.float64)
    if len(x) <= k + 1:
        return np.ones(len(x), bool)
    d, _ = cKDTree(x).query(x, k=k + 1, workers=-1)
    kth = d[:, -1]
    return kth <= factor * max(float(np.median(kth)), 1e-12)


def _clean(means: np.ndarray, opacities: np.ndarray | None, min_opacity: float, where: str) -> tuple[np.ndarray, np.ndarray]:
    means = np.asarray(means, np.float64).reshape(-1, 3)
    w = np.ones(len(means)) if opacities is None else np.asarray(opacities, np.float64).reshape(-1)
    ok = np.all(np.isfinite(means), axis=1) & np.isfinite(w)
    if opacities is not None:
        ok &= w >= min_opacity
    if ok.sum() < 200:
        raise NotAHumanError(f"{where}: needs at least 200 finite Gaussians with opacity >= {min_opacity} to detect a body, "
                             f"got {int(ok.sum())} of {len(means)}: the cloud is empty or degenerate")
    x, w = means[ok], np.maximum(w[ok], 1e-3)
    dense = dense_mask(x)  # floaters would set the height range and the end slices
    if dense.sum() >= 200:
        x, w = x[dense], w[dense]
    center = np.array([_weighted_quantile(x[:, i], w, 0.5) for i in range(3)])
    r = np.linalg.norm(x - center, axis=1)
    keep = r <= _weighted_quantile(r, w, 0.99)  # far floaters do not tilt the axes
    return x[keep], w[keep]


def _mirror_axis(x: np.ndarray, center: np.ndarray, normal: np.ndarray, samples: int = 2000) -> np.ndarray:
    """The unit direction ``L`` perpendicular to ``normal`` across whose plane (through ``center``) the
    points are most nearly mirror-symmetric: the smallest mean distance of the reflected points to
    the cloud, over 60 directions (3 deg apart), then refined to 0.5 deg."""
    from scipy.spatial import cKDTree

    n = normal / np.linalg.norm(normal)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    rng = np.random.default_rng(0)
    sub = x[rng.choice(len(x), size=min(samples, len(x)), replace=False)] - center
    tree = cKDTree(x - center)

    def score(theta: float) -> float:
        lat = np.cos(theta) * a + np.sin(theta) * b
        refl = sub - 2.0 * (sub @ lat)[:, None] * lat
        return float(np.mean(tree.query(refl)[0]))

    coarse = np.radians(np.arange(0.0, 180.0, 3.0))
    best = coarse[int(np.argmin([score(t) for t in coarse]))]
    fine = best + np.radians(np.arange(-3.0, 3.01, 0.5))
    best = fine[int(np.argmin([score(t) for t in fine]))]
    return np.cos(best) * a + np.sin(best) * b


def detect_frame(
    means: np.ndarray,
    opacities: np.ndarray | None = None,
    up: str = "auto",
    min_opacity: float = 0.1,
    where: str = "splat",
) -> SplatFrame:
    """Detect the world map of a standing human splat (module docstring).

    Args:
        means: Gaussian centres in the PLY's frame, shape (N, 3).
        opacities: Opacity in (0, 1) per Gaussian, shape (N,); None = all 1.
        up: ``"auto"`` or the PLY axis that points up (``"+y"``, ``"-y"``, ``"+z"``, ...).
        min_opacity: Gaussians below this are ignored.
        where: Name of the input for messages (e.g. the file).

    Raises:
        NotAHumanError: for an empty or degenerate cloud.
        ValueError: for an ``up`` not in ``UP_CHOICES``.
    """
    if up not in UP_CHOICES:
        raise ValueError(f"up must be one of {list(UP_CHOICES)}, got {up!r}")
    x, w = _clean(means, opacities, min_opacity, where)
    c = np.average(x, axis=0, weights=w)
    cov = np.cov((x - c).T, aweights=w)
    evals, evecs = np.linalg.eigh(cov)  # ascending
    if not evals[0] > 1e-12 * max(evals[-1], 1e-30) or not evals[-1] > 0:
        raise NotAHumanError(f"{where}: the Gaussians lie on a line or a plane (principal variances {evals.tolist()}): "
                             "not a body")
    if up == "auto":
        # The body is thinnest front to back (smallest principal axis). In the frontal plane, up is
        # the line of mirror symmetry: arms and spread legs can match the height (star, T), so the
        # largest variance alone does not tell up from left.
        lat = _snap(_mirror_axis(x, c, _snap(evecs[:, 0])))
        depth = _snap(evecs[:, 0])
        depth = depth - (depth @ lat) * lat
        depth /= np.linalg.norm(depth)
        u = np.cross(depth, lat)
        u = _snap(u)
    else:
        u = axis_rotation(up)[1]
        # lateral and depth axes perpendicular to up
        lat = evecs[:, 1] - (evecs[:, 1] @ u) * u
        if np.linalg.norm(lat) < 0.5:
            lat = evecs[:, 2] - (evecs[:, 2] @ u) * u
        lat = _snap(_mirror_axis(x, c, _snap(np.cross(u, lat / np.linalg.norm(lat)))))
    lat = lat - (lat @ u) * u
    lat /= np.linalg.norm(lat)
    depth = np.cross(u, lat)

    h = x @ u
    lo, hi = _weighted_quantile(h, w, 0.002), _weighted_quantile(h, w, 0.998)
    height = hi - lo
    if not height > 0:
        raise NotAHumanError(f"{where}: the cloud has no height along its up axis")

    def spread(sel: np.ndarray) -> float:
        if sel.sum() < 5:
            return 1e-9
        v = x[sel] @ lat
        return max(_weighted_quantile(v, w[sel], 0.9) - _weighted_quantile(v, w[sel], 0.1), 1e-9)

    bottom = h <= lo + 0.06 * height
    top = h >= hi - 0.06 * height
    up_conf = float(np.log(spread(bottom) / spread(top)))
    if up == "auto" and up_conf < 0:  # the wide end is at the top: flip
        u, depth, h, up_conf = -u, -depth, -h, -up_conf
        lo, hi = -hi, -lo
        bottom, top = top, bottom
    elif up != "auto":
        up_conf = float("inf")

    # Facing: toes ahead of the shins along the depth axis.
    shin = (h >= lo + 0.12 * height) & (h <= lo + 0.22 * height)
    feet = h <= lo + 0.05 * height
    lead = 0.0
    if feet.sum() >= 5 and shin.sum() >= 5:
        d = x @ depth
        lead = np.average(d[feet], weights=w[feet]) - np.average(d[shin], weights=w[shin])
    if lead < 0:
        depth, lat, lead = -depth, -lat, -lead
    f = _snap(depth)
    f = f - (f @ u) * u
    f /= np.linalg.norm(f)
    rotation = np.stack([np.cross(u, f), u, f])

    unit, scale = "unknown", 1.7 / height
    for name, s in _UNITS:
        if _HEIGHT_RANGE_M[0] <= height * s <= _HEIGHT_RANGE_M[1]:
            unit, scale = name, s
            break
    if unit == "unknown":
        logger.warning("%s: height %.4g in file units fits no unit (m, cm, mm) for a 1.2-2.3 m person; scaling it to 1.7 m",
                       where, height)
    y = scale * (x @ rotation.T)
    hips = (y[:, 1] >= scale * (lo + 0.45 * height)) & (y[:, 1] <= scale * (lo + 0.60 * height))
    mid = y[hips] if hips.sum() >= 5 else y
    translation = -np.array([np.median(mid[:, 0]), scale * lo, np.median(mid[:, 2])])
    frame = SplatFrame(rotation, float(scale), translation, _label(u), _label(f), unit, float(height * scale),
                       up_conf, float(lead * scale))
    logger.info("%s: up %s, forward %s, unit %s (height %.3f m), confidence up %.2f, facing %.3f m", where, frame.up,
                frame.forward, frame.unit, frame.height_m, frame.up_confidence, frame.facing_confidence)
    return frame


def check_humanlike(means: np.ndarray, opacities: np.ndarray | None, frame: SplatFrame, min_opacity: float = 0.1,
                    where: str = "splat") -> dict:
    """Proportions of the cloud in the detected frame; ``NotAHumanError`` when no standing human has them.

    A standing human (T, A, star or da pose, clothed) is thin front to back: depth (2-98 % range)
    at most 0.5 of the height, width between 0.12 and 1.4 of the height, and most of the mass within
    a narrow column at hip height.

    Returns:
        ``{"height_m", "width_ratio", "depth_ratio"}``.
    """
    x, w = _clean(means, opacities, min_opacity, where)
    y = x @ (frame.scale * frame.rotation).T + frame.translation
    ext = np.array([_weighted_quantile(y[:, i], w, 0.98) - _weighted_quantile(y[:, i], w, 0.02) for i in range(3)])
    height = max(float(ext[1]), 1e-9)
    out = {"height_m": float(ext[1]), "width_ratio": float(ext[0] / height), "depth_ratio": float(ext[2] / height)}
    if out["depth_ratio"] > 0.5 or not 0.12 <= out["width_ratio"] <= 1.4:
        raise NotAHumanError(
            f"{where}: does not look like a standing human: width/height {out['width_ratio']:.2f} (a body: 0.12-1.4), "
            f"depth/height {out['depth_ratio']:.2f} (a body: <= 0.5) after detecting up {frame.up}, unit {frame.unit}. "
            "If it is a human in an unusual frame, give the up axis (--up / avatar.fit_up) or the frame "
            "(avatar.ply_transform); for another body, give a skinned template (avatar.template); an object "
            "belongs in objects: [{type: ply, ...}].")
    return out
