"""Body regions from skinning weights: each particle takes the region of its most-weighted joint.

Regions let a config give the torso, head, arms or legs their own material. The built-in map is
for CMU-named rigs (Anny's ``cmu_mb``); a joint not listed falls into ``"other"``.

``"belly"`` is cut out of the torso by position (canonical space: y up, facing +z): torso particles
between the heights of the ``Hips`` and ``Spine1`` heads and in front of the spine (z greater than
the mean z of the ``Hips``, ``LowerBack`` and ``Spine`` heads plus ``belly_margin_m``). It needs the
particles' canonical positions and the rig's joint heads; without them no particle is belly.

Garments (``"shirt"``, ``"shorts"``, ``"shoes"``, ``"hair"``) come from the avatar's own
segmentation (``Avatar.garments``, e.g. Anny's outfit), not from the skeleton: a surface Gaussian
has its own label, an interior particle takes the label of its nearest surface Gaussian when that
one is within ``depth_m`` (a garment is a layer, not the body under it). ``garment_labels`` gives
them; a config's garment entries override the body region's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CMU_REGIONS", "REGION_NAMES", "BODY_REGIONS", "GARMENT_REGIONS", "label_regions", "garment_labels"]

#: Region name -> joint names (CMU / Anny ``cmu_mb`` rig).
CMU_REGIONS: dict[str, tuple[str, ...]] = {
    "torso": ("Hips", "LowerBack", "Spine", "Spine1", "LHipJoint", "RHipJoint", "LeftShoulder", "RightShoulder"),
    "head": ("Neck", "Neck1", "Head"),
    "left_arm": ("LeftArm", "LeftForeArm", "LeftHand", "LThumb", "LeftFingerBase", "LeftHandFinger1", "LeftHandIndex1"),
    "right_arm": ("RightArm", "RightForeArm", "RightHand", "RThumb", "RightFingerBase", "RightHandFinger1",
                  "RightHandIndex1"),
    "left_leg": ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"),
    "right_leg": ("RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"),
}

#: Region names in index order; ``label_regions`` returns indices into this tuple.
BODY_REGIONS: tuple[str, ...] = tuple(CMU_REGIONS) + ("belly", "other")
GARMENT_REGIONS: tuple[str, ...] = ("shirt", "shorts", "shoes", "hair")
REGION_NAMES: tuple[str, ...] = BODY_REGIONS + GARMENT_REGIONS


def label_regions(skin_indices: np.ndarray, skin_weights: np.ndarray, joint_names: list[str],
                  positions: np.ndarray | None = None, heads: np.ndarray | None = None,
                  belly_margin_m: float = 0.0) -> np.ndarray:
    """Region index (into ``REGION_NAMES``) of each particle, from its most-weighted joint.

    Args:
        skin_indices: Joint indices, shape (P, k), int.
        skin_weights: Weights, shape (P, k).
        joint_names: The rig's joint names, length J.
        positions: Canonical particle positions [m], shape (P, 3), for the belly (optional).
        heads: The rig's rest joint heads [m], shape (J, 3), for the belly (optional).
        belly_margin_m: How far in front of the spine the belly starts [m].

    Returns:
        Region indices, shape (P,), int32; joints in no region map to ``"other"``.
    """
    joint_region = np.full(len(joint_names), REGION_NAMES.index("other"), np.int32)
    for r, joints in enumerate(CMU_REGIONS.values()):
        for j, name in enumerate(joint_names):
            if name in joints:
                joint_region[j] = r
    dominant = skin_indices[np.arange(len(skin_indices)), np.argmax(skin_weights, axis=1)]
    region = joint_region[dominant]
    spine = ("Hips", "LowerBack", "Spine", "Spine1")
    if positions is not None and heads is not None and all(n in joint_names for n in spine):
        h = np.asarray(heads, np.float64)
        hips, lower, mid, chest = (h[joint_names.index(n)] for n in spine)
        x = np.asarray(positions, np.float64)
        front = float(np.mean([hips[2], lower[2], mid[2]])) + belly_margin_m
        belly = ((region == REGION_NAMES.index("torso")) & (x[:, 1] > hips[1]) & (x[:, 1] < chest[1]) & (x[:, 2] > front))
        region = np.where(belly, REGION_NAMES.index("belly"), region).astype(np.int32)
    return region


def garment_labels(positions: np.ndarray, surface_means: np.ndarray, surface_garments: np.ndarray,
                   garment_names: tuple[str, ...], depth_m: float, num_surface: int) -> np.ndarray:
    """Region index (into ``REGION_NAMES``) of the garment each particle belongs to, -1 for none.

    Args:
        positions: Canonical particle positions [m], shape (P, 3); rows ``0 .. num_surface - 1``
            are the surface Gaussians themselves.
        surface_means: The surface Gaussians' centres [m], shape (N, 3).
        surface_garments: Their garment labels (indices into ``garment_names``; 0 or a name not in
            ``GARMENT_REGIONS`` = none), shape (N,).
        garment_names: Names of the labels.
        depth_m: Interior particles within this distance [m] of a garment Gaussian (their nearest
            surface Gaussian) belong to that garment.
        num_surface: N.

    Returns:
        Shape (P,), int32.
    """
    from scipy.spatial import cKDTree

    to_region = np.array([REGION_NAMES.index(n) if n in GARMENT_REGIONS else -1 for n in garment_names], np.int32)
    out = np.full(len(positions), -1, np.int32)
    if len(to_region) == 0 or np.all(to_region < 0):
        return out
    out[:num_surface] = to_region[surface_garments[:num_surface]]
    dist, nearest = cKDTree(np.asarray(surface_means, np.float64)).query(np.asarray(positions[num_surface:], np.float64))
    inner = to_region[surface_garments[nearest]]
    out[num_surface:] = np.where(dist <= depth_m, inner, -1)
    return out
