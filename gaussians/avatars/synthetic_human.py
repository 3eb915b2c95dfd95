"""Synthetic "trained" human splats with known ground truth (tests and benchmarks of the template fit).

Anny's own surface Gaussians with a given phenotype are posed in a canonical-pose hypothesis
(``gaussians.avatars.canonical_pose``), dressed in a loose skirt layer (body Gaussians between the hips and
the knees pushed 3-6 cm out from the body's vertical axis), joined by floaters (uniform in the
bounding box grown by 0.2 m, random opacity), and moved into another frame and unit (z up, y down,
centimetres, ...), as trainers write them. The truth (pose, joint heads, weights, which Gaussians
are body) stays in the world frame, with the world -> file map to compare against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gaussians.avatars.canonical_pose import hypothesis_rotations
from gaussians.core.types import GaussianCloud

__all__ = ["SyntheticSplat", "FILE_FRAMES", "synthetic_splat", "random_phenotype", "fit_errors"]

#: File frames: name -> (rotation world -> file, scale world -> file units).
FILE_FRAMES = {
    "y_up_m": (np.eye(3), 1.0),
    "z_up_cm": (np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), 100.0),  # world y -> file z
    "y_down_m": (np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]), 1.0),  # camera-space trainers
    "z_up_mm": (np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), 1000.0),  # z up, facing file +x
}


@dataclass
class SyntheticSplat:
    """A synthetic trained splat and its truth.

    Attributes:
        cloud: The Gaussians in the file frame and unit.
        body: True for Anny's body Gaussians (not skirt, not floaters), shape (N,).
        pose: The canonical-pose hypothesis used.
        world_to_file: 4x4 map (float64) world [m] -> file frame.
        heads_world: Posed joint heads [m], shape (J, 3), world frame.
        skin_indices / skin_weights: Anny's weights of the body Gaussians (rows of ``cloud`` where
            ``body``), shape (B, k).
        joint_names: The rig's joint names.
    """

    cloud: GaussianCloud
    body: np.ndarray
    pose: str
    world_to_file: np.ndarray
    heads_world: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    joint_names: list


def synthetic_splat(
    pose: str = "t",
    frame: str = "y_up_m",
    phenotype: dict | None = None,
    num_gaussians: int = 8000,
    floaters: float = 0.10,
    skirt: bool = True,
    yaw_deg: float = 0.0,
    perturb_deg: float = 4.0,
    seed: int = 0,
) -> SyntheticSplat:
    """Build one (module docstring). ``perturb_deg``: random extra rotation of the limbs (uniform, each axis)."""
    from gaussians.avatars.anny import build_anny_avatar
    from gaussians.core.skinning import lbs_numpy, posed_heads
    from gaussians.motion.base import forward_kinematics

    if frame not in FILE_FRAMES:
        raise ValueError(f"frame must be one of {sorted(FILE_FRAMES)}, got {frame!r}")
    rng = np.random.default_rng(seed)
    av = build_anny_avatar(num_gaussians=num_gaussians, phenotype=phenotype, seed=seed)
    rig = av.rig
    rot = hypothesis_rotations(rig, pose)
    for name in ("LeftArm", "RightArm", "LeftForeArm", "RightForeArm", "LeftUpLeg", "RightUpLeg", "Spine1", "Head"):
        a = np.radians(rng.uniform(-perturb_deg, perturb_deg, 3))
        c, s = np.cos(a), np.sin(a)
        rx = np.array([[1, 0, 0], [0, c[0], -s[0]], [0, s[0], c[0]]])
        ry = np.array([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]])
        rz = np.array([[c[2], -s[2], 0], [s[2], c[2], 0], [0, 0, 1]])
        j = rig.index(name)
        rot[j] = rz @ ry @ rx @ rot[j]
    skin = forward_kinematics(rig, rot)
    means = lbs_numpy(av.cloud.means, av.skin_indices, av.skin_weights, skin).astype(np.float64)
    heads = posed_heads(rig.heads, skin)
    n = len(means)
    parts = [means]
    opac = [av.cloud.opacity_logits]
    sh = [av.cloud.sh]
    scales = [av.cloud.log_scales]
    if skirt:
        hips_y = heads[rig.index("Hips"), 1]
        knee_y = 0.5 * (heads[rig.index("LeftLeg"), 1] + heads[rig.index("RightLeg"), 1])
        band = np.flatnonzero((means[:, 1] < hips_y) & (means[:, 1] > knee_y + 0.05))
        pick = rng.choice(band, size=min(len(band), n // 20), replace=False)
        axis = heads[rig.index("Hips")]
        d = means[pick] - axis
        d[:, 1] = 0.0
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        parts.append(means[pick] + d * rng.uniform(0.03, 0.06, (len(pick), 1)))
        opac.append(av.cloud.opacity_logits[pick])
        sh.append(av.cloud.sh[pick])
        scales.append(av.cloud.log_scales[pick])
    nf = int(floaters * n)
    lo, hi = means.min(0) - 0.2, means.max(0) + 0.2
    parts.append(rng.uniform(lo, hi, (nf, 3)))
    opac.append(rng.uniform(-2.0, 3.0, nf).astype(np.float32))
    sh.append(rng.normal(0.0, 0.5, (nf,) + av.cloud.sh.shape[1:]).astype(np.float32))
    scales.append(np.full((nf, 3), np.log(0.01), np.float32))
    world = np.concatenate(parts)
    r, s = FILE_FRAMES[frame]
    c, sn = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    yaw = np.array([[c, 0, sn], [0, 1, 0], [-sn, 0, c]])
    w2f = np.eye(4)
    w2f[:3, :3] = s * r @ yaw
    w2f[:3, 3] = rng.uniform(-1.0, 1.0, 3) * s
    total = len(world)
    quats = np.zeros((total, 4), np.float32)
    quats[:, 0] = 1.0
    cloud = GaussianCloud((world @ w2f[:3, :3].T + w2f[:3, 3]).astype(np.float32),
                          (np.concatenate(scales) + np.float32(np.log(s))).astype(np.float32), quats,
                          np.concatenate(opac).astype(np.float32), np.concatenate(sh).astype(np.float32))
    body = np.zeros(total, bool)
    body[:n] = True
    return SyntheticSplat(cloud, body, pose, w2f, heads, av.skin_indices.copy(), av.skin_weights.copy(), list(rig.joint_names))


def random_phenotype(seed: int) -> dict:
    """An adult Anny phenotype: five values uniform in [0.25, 0.75], age in [0.4, 0.6]."""
    rng = np.random.default_rng(seed)
    p = {k: float(rng.uniform(0.25, 0.75)) for k in ("gender", "muscle", "weight", "height", "proportions")}
    p["age"] = float(rng.uniform(0.4, 0.6))
    return p


def fit_errors(syn: SyntheticSplat, fit) -> dict:
    """A ``gaussians.TemplateFit`` of ``syn`` against its truth, in the fit's canonical frame.

    Returns:
        ``{"surface_mean_m"}`` (body Gaussians to the fitted surface), ``{"joint_mean_m", "joint_max_m"}``
        (posed joint heads), ``{"weights_within_0.1"}`` (fraction of body Gaussians whose transferred
        weights are within L1 0.1 of the truth), ``{"pose_ok"}``, plus the per-Gaussian ``l1`` and
        ``distance_m`` arrays.
    """
    from gaussians.avatars.canonical_pose import posed_rig
    from gaussians.avatars.ply_template import transfer_weights, transform_cloud
    from gaussians.core.skinning import dense_weights

    canon = transform_cloud(syn.cloud, fit.transform)
    idx, w, dist = transfer_weights(canon.means, fit.template, 4)
    w2f, t = syn.world_to_file, fit.transform
    heads_true = (syn.heads_world @ w2f[:3, :3].T + w2f[:3, 3]) @ t[:3, :3].T + t[:3, 3]
    err = np.linalg.norm(posed_rig(fit.template.rig, fit.template.canonical_pose).heads - heads_true, axis=1)
    j = len(fit.template.rig)
    b = syn.body
    l1 = np.abs(dense_weights(syn.skin_indices, syn.skin_weights, j) - dense_weights(idx[b], w[b], j)).sum(1)
    return {"pose_ok": fit.pose == syn.pose, "surface_mean_m": float(dist[b].mean()), "joint_mean_m": float(err.mean()),
            "joint_max_m": float(err.max()), "weights_within_0.1": float(np.mean(l1 <= 0.1)), "l1": l1,
            "distance_m": dist}
