"""Per-Gaussian colours of the Anny avatar.

Anny ships no colour skin texture, only grey-level region masks on its UV layout
(``anny/data/mpfb2/textures/mpfb_*.jpg``: lips, face, eyelids, ears, nails, inside of the mouth, ...)
and a body-part segmentation (``anny/data/segmentation/``). We sample those at each Gaussian's UV
coordinates and compose a skin colour with region tints, eyes (sclera, iris, pupil), and optionally
a simple outfit (T-shirt, shorts, shoes, hair cap) so that limb and head rotations read well in a
render. Small per-Gaussian noise gives a textured look. Everything is vectorised; Pillow (present
through imageio) reads the images and is imported inside the functions; without it, or without the
files, the colours fall back to region-only tints.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gaussians.core.types import Rig

logger = logging.getLogger(__name__)

SKIN_RGB = np.array([0.80, 0.60, 0.49])
_TINTS = {  # mask file stem -> (colour, strength)
    "mpfb_face": ((0.83, 0.56, 0.50), 0.25),
    "mpfb_ears": ((0.84, 0.56, 0.49), 0.35),
    "mpfb_eyelids": ((0.66, 0.48, 0.42), 0.45),
    "mpfb_lips": ((0.72, 0.44, 0.42), 0.60),
    "mpfb_aureolae": ((0.58, 0.38, 0.32), 0.80),
    "mpfb_fingernails": ((0.92, 0.78, 0.74), 0.85),
    "mpfb_toenails": ((0.92, 0.78, 0.74), 0.85),
    "mpfb_inside-mouth": ((0.45, 0.16, 0.16), 0.95),
}
_SEGMENT_NAMES = [
    "body", "head", "hand.R", "hand.L", "eye_back.L", "eye_front.L", "eye_back.R", "eye_front.R",
    "eye_cavity.R", "eye_cavity.L", "mouth_cavity", "foot.L", "foot.R", "tongue",
]
SHIRT_RGB = np.array([0.16, 0.34, 0.66])
SHORTS_RGB = np.array([0.13, 0.13, 0.15])
SHOE_RGB = np.array([0.92, 0.92, 0.90])
SOLE_RGB = np.array([0.25, 0.25, 0.27])
HAIR_RGB = np.array([0.17, 0.11, 0.07])


def _load_gray(path: Path) -> np.ndarray | None:
    try:
        from PIL import Image

        with Image.open(path) as im:
            return np.asarray(im.convert("L"), dtype=np.float32) / 255.0
    except Exception as exc:  # missing Pillow or file: fall back to region tints
        logger.warning("could not read texture %s (%s); using plain tints", path, exc)
        return None


def _sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a (H, W[, C]) image at UVs (N, 2) with v up (row = (1 - v) * H)."""
    h, w = image.shape[:2]
    x = np.clip(uv[:, 0] * w - 0.5, 0, w - 1)
    y = np.clip((1.0 - uv[:, 1]) * h - 0.5, 0, h - 1)
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def segment_labels(uv: np.ndarray, anny_data_dir: Path) -> np.ndarray:
    """Body-part label per point (index into the segmentation names, -1 = unknown), shape (N,)."""
    labels = np.full(len(uv), -1, dtype=np.int64)
    try:
        import yaml
        from PIL import Image

        colors = yaml.safe_load((anny_data_dir / "segmentation" / "body_parts_segmentation.yaml").read_text())["colors"]
        with Image.open(anny_data_dir / "segmentation" / "body_parts_segmentation.png") as im:
            seg = np.asarray(im.convert("RGB"), dtype=np.int64)
    except Exception as exc:
        logger.warning("could not read the Anny segmentation (%s); no body-part labels", exc)
        return labels
    h, w = seg.shape[:2]
    px = seg[np.clip(((1.0 - uv[:, 1]) * h).astype(np.int64), 0, h - 1), np.clip((uv[:, 0] * w).astype(np.int64), 0, w - 1)]
    for i, name in enumerate(_SEGMENT_NAMES):
        if name in colors:
            labels[np.all(np.abs(px - np.asarray(colors[name])) < 8, axis=1)] = i
    return labels


#: Segmentation parts hidden in a closed-mouth rest pose (not given surface Gaussians).
HIDDEN_PARTS = ("mouth_cavity", "tongue", "eye_cavity.L", "eye_cavity.R", "eye_back.L", "eye_back.R")


def visible_face_mask(face_uv_centroids: np.ndarray, anny_data_dir: Path) -> np.ndarray:
    """Triangles outside the hidden parts (mouth and eye cavities, tongue, eye backs), shape (T,), bool."""
    labels = segment_labels(face_uv_centroids, anny_data_dir)
    hidden = np.isin(labels, [_SEGMENT_NAMES.index(name) for name in HIDDEN_PARTS])
    return ~hidden


def _mix(rgb: np.ndarray, target, alpha: np.ndarray) -> np.ndarray:
    alpha = np.clip(alpha, 0.0, 1.0)[:, None]
    return rgb * (1 - alpha) + np.asarray(target, np.float64) * alpha


def _bone_t(points: np.ndarray, rig: Rig, j: int) -> np.ndarray:
    """Projection parameter of points along bone j (0 at the head, 1 at the tail)."""
    h = rig.heads[j].astype(np.float64)
    d = rig.tails[j].astype(np.float64) - h
    return (points - h) @ d / max(float(d @ d), 1e-12)


def avatar_colors(
    points: np.ndarray,
    uv: np.ndarray,
    dominant_joint: np.ndarray,
    rig: Rig,
    anny_data_dir: Path,
    outfit: bool = True,
    seed: int = 0,
    segments_out: np.ndarray | None = None,
) -> np.ndarray:
    """Colours of the avatar's surface Gaussians.

    Args:
        points: Canonical Gaussian centres [m] (y up, facing +z), shape (N, 3).
        uv: Anny texture coordinates of each Gaussian, shape (N, 2).
        dominant_joint: Joint with the largest skinning weight, shape (N,), int.
        rig: The avatar rig (CMU joint names expected for the outfit; otherwise no outfit).
        anny_data_dir: The ``anny/data`` folder.
        outfit: Add T-shirt, shorts, shoes and a hair cap.
        seed: Seed of the per-Gaussian colour noise.
        segments_out: Optional int32 array (N,) that receives each Gaussian's garment
            (``GARMENT_NAMES`` index: 0 none, then shirt, shorts, shoes, hair).

    Returns:
        Colours in [0, 1], shape (N, 3), float64.
    """
    n = len(points)
    rng = np.random.default_rng(seed + 1)
    rgb = np.tile(SKIN_RGB, (n, 1))
    tex = anny_data_dir / "mpfb2" / "textures"
    masks = {}
    for stem, (color, strength) in _TINTS.items():
        image = _load_gray(tex / f"{stem}.jpg")
        if image is not None:
            masks[stem] = _sample(image, uv)
            rgb = _mix(rgb, color, strength * masks[stem])
    labels = segment_labels(uv, anny_data_dir)
    lab = {name: labels == i for i, name in enumerate(_SEGMENT_NAMES)}
    rgb[lab["tongue"]] = (0.74, 0.36, 0.38)
    rgb[lab["mouth_cavity"] | lab["eye_cavity.L"] | lab["eye_cavity.R"]] = (0.42, 0.18, 0.18)
    for side in ("L", "R"):
        eye = lab[f"eye_front.{side}"] | lab[f"eye_back.{side}"]
        if not eye.any():
            continue
        rgb[eye] = (0.94, 0.93, 0.90)
        center = points[eye].mean(axis=0)
        d = points[eye] - center
        cos = d[:, 2] / np.maximum(np.linalg.norm(d, axis=1), 1e-9)  # eyes look along +z
        ang = np.arccos(np.clip(cos, -1, 1))
        idx = np.flatnonzero(eye)
        rgb[idx[ang < 0.42]] = (0.33, 0.22, 0.12)
        rgb[idx[ang < 0.17]] = (0.04, 0.03, 0.03)
    rgb *= rng.normal(1.0, 0.025, size=(n, 1))
    names = rig.joint_names
    if outfit and all(name in names for name in ("Hips", "LowerBack", "Spine", "Neck", "Head", "LeftArm", "RightArm", "LeftUpLeg", "RightUpLeg")):
        rgb = _outfit(points, rgb, lab, masks, dominant_joint, rig, rng, segments_out)
    return np.clip(rgb, 0.0, 1.0)


#: Garment labels of the outfit (``avatar_colors(segments_out=...)``); 0 = bare skin.
GARMENT_NAMES: tuple[str, ...] = ("none", "shirt", "shorts", "shoes", "hair")


def _outfit(points, rgb, lab, masks, dominant_joint, rig: Rig, rng, segments_out=None) -> np.ndarray:
    names = rig.joint_names
    y = points[:, 1]
    idx = {name: rig.index(name) for name in names}
    arm_chain = {n for n in names if any(n.startswith(p) for p in ("LeftArm", "LeftForeArm", "LeftHand", "LeftFinger", "LThumb", "RightArm", "RightForeArm", "RightHand", "RightFinger", "RThumb"))}
    leg_chain = {n for n in names if any(n.startswith(p) for p in ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe", "RightUpLeg", "RightLeg", "RightFoot", "RightToe"))}
    dom_name = np.array(names)[dominant_joint]
    on_arm = np.isin(dom_name, sorted(arm_chain))
    on_leg = np.isin(dom_name, sorted(leg_chain))
    head = lab["head"] | lab["eye_front.L"] | lab["eye_front.R"] | lab["eye_back.L"] | lab["eye_back.R"] | lab["mouth_cavity"] | lab["tongue"]
    hands = lab["hand.L"] | lab["hand.R"]
    feet = lab["foot.L"] | lab["foot.R"]
    heads = rig.heads
    lb, sp, neck = heads[idx["LowerBack"]], heads[idx["Spine"]], heads[idx["Neck"]]
    waist_y = lb[1] + 0.55 * (sp[1] - lb[1])
    collar_y = neck[1] - 0.025
    torso = ~head & ~hands & ~feet & ~on_arm & ~on_leg
    sleeve = np.zeros(len(points), bool)
    for side in ("Left", "Right"):
        j = idx[f"{side}Arm"]
        sleeve |= (dominant_joint == j) & (_bone_t(points, rig, j) < 0.45)
    shirt = (torso & (y > waist_y) & (y < collar_y)) | (sleeve & ~hands)
    # A round (U-shaped) neckline at the front.
    u = np.clip(1.0 - ((points[:, 0] - neck[0]) / 0.075) ** 2, 0.0, 1.0)
    shirt &= ~((points[:, 2] > neck[2]) & (y > collar_y - 0.055 * u))
    ups = [heads[idx[f"{side}UpLeg"]] + 0.42 * (rig.tails[idx[f"{side}UpLeg"]] - heads[idx[f"{side}UpLeg"]]) for side in ("Left", "Right")]
    hem_y = 0.5 * (ups[0][1] + ups[1][1])
    shorts = ~head & ~hands & ~feet & ~on_arm & ~shirt & (y <= waist_y) & (y >= hem_y)
    fabric_noise = rng.normal(1.0, 0.04, size=(len(points), 1))
    rgb = np.where(shirt[:, None], SHIRT_RGB * fabric_noise, rgb)
    rgb = np.where(shorts[:, None], SHORTS_RGB * fabric_noise, rgb)
    sole = feet & (y < 0.02)
    rgb = np.where((feet & ~sole)[:, None], SHOE_RGB * fabric_noise, rgb)
    rgb = np.where(sole[:, None], SOLE_RGB, rgb)
    # Hair cap: the top and back of the head, away from the face and the ears.
    eyes = lab["eye_front.L"] | lab["eye_front.R"]
    eye_y = points[eyes, 1].mean() if eyes.any() else heads[idx["Head"]][1] + 0.05
    eye_z = points[eyes, 2].mean() if eyes.any() else heads[idx["Head"]][2] + 0.08
    face_like = sum(masks[k] for k in ("mpfb_face", "mpfb_eyelids", "mpfb_lips") if k in masks) if masks else 0.0
    ears = masks.get("mpfb_ears", np.zeros(len(points)))
    top = y > eye_y + 0.04
    back = (points[:, 2] < eye_z - 0.075) & (y > heads[idx["Head"]][1] + 0.015)
    hair = lab["head"] & (top | back) & (ears < 0.3) & (np.asarray(face_like) < 0.3)
    hair_noise = rng.normal(1.0, 0.10, size=(len(points), 1))
    rgb = np.where(hair[:, None], HAIR_RGB * hair_noise, rgb)
    if segments_out is not None:
        for name, mask in (("shirt", shirt), ("shorts", shorts), ("shoes", feet), ("hair", hair)):
            segments_out[mask] = GARMENT_NAMES.index(name)
    return rgb
