"""Body regions from skinning weights: each particle takes the region of its most-weighted joint.

Regions let a config give the torso, head, arms or legs their own material. The built-in map is
for CMU-named rigs (Anny's ``cmu_mb``); a joint not listed falls into ``"other"``.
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
REGION_NAMES: tuple[str, ...] = tuple(CMU_REGIONS) + ("other",)


def label_regions(skin_indices: np.ndarray, skin_weights: np.ndarray, joint_names: list[str],
                  regions: dict[str, tuple[str, ...]] = CMU_REGIONS) -> np.ndarray:
    """Region index (into ``REGION_NAMES``) of each particle, from its most-weighted joint.

    Args:
        skin_indices: Joint indices, shape (P, k), int.
        skin_weights: Weights, shape (P, k).
        joint_names: The rig's joint names, length J.
        regions: Region name -> joint names (default: ``CMU_REGIONS``).

    Returns:
        Region indices, shape (P,), int32; joints in no region map to ``"other"``.
    """
    names = tuple(regions) + ("other",)
    joint_region = np.full(len(joint_names), len(names) - 1, np.int32)
    for r, joints in enumerate(regions.values()):
        for j, name in enumerate(joint_names):
            if name in joints:
                joint_region[j] = r
    dominant = skin_indices[np.arange(len(skin_indices)), np.argmax(skin_weights, axis=1)]
    return joint_region[dominant]
