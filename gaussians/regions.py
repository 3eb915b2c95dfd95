"""Body regions from skinning weights: each particle takes the region of its most-weighted joint.

Regions let a config give the torso, head, arms or legs their own material. The built-in map is
for CMU-named rigs (Anny's ``cmu_mb``); a joint not listed falls into ``"other"``.

``"belly"`` is cut out of the torso by position (canonical space: y up, facing +z): torso particles
between the heights of the ``Hips`` and ``Spine1`` heads and in front of the spine (z greater than
the mean z of the ``Hips``, ``LowerBack`` and ``Spine`` heads plus ``belly_margin_m``). It needs the
particles' canonical positions and the rig's joint heads; without them no particle is belly.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CMU_REGIONS", "REGION_NAMES", "label_regions"]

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
REGION_NAMES: tuple[str, ...] = tuple(CMU_REGIONS) + ("belly", "other")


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
