"""Automatic BVH -> rig joint maps (gaussians.motion.joint_matching) and their use in retargeting (CPU, no Anny).

The rig is a hand-made copy of Anny's ``cmu_mb`` rig (its 31 joint names and hierarchy, rest heads
and tails rounded from Anny's A-pose), so the shipped CMU map fits it exactly.
"""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest

from gaussians import Rig
from gaussians.motion.bvh import read_bvh
from gaussians.motion.joint_matching import match_joints, parse_joint_name
from gaussians.motion.retarget import CMU_TO_ANNY_CMU_MB, resolve_joint_map, retarget_bvh

SIDES = (("Left", 1.0), ("Right", -1.0))


def sided(text, side: str):
    """``{Side}`` -> Left/Right, ``{side}`` -> left/right, ``{S}`` -> L/R, ``{s}`` -> l/r in ``text`` (None kept)."""
    if text is None:
        return None
    for key, value in (("{Side}", side), ("{side}", side.lower()), ("{S}", side[0]), ("{s}", side[0].lower())):
        text = text.replace(key, value)
    return text


def expand(rows):
    """Rows ``(name, parent, *vectors)`` with ``{Side}``-style templates: one row per side, x of the vectors
    negated on the right; other rows once. Parents stay before children."""
    out = []
    for name, parent, *vecs in rows:
        if "{" in name:
            for side, sign in SIDES:
                out.append((sided(name, side), sided(parent, side), *[(sign * v[0], v[1], v[2]) for v in vecs]))
        else:
            out.append((name, parent, *vecs))
    return out


def expand_map(pairs) -> dict[str, str]:
    out = {}
    for k, v in pairs:
        for side, _ in SIDES if "{" in k else (("Left", 1.0),):
            out[sided(k, side)] = sided(v, side)
    return out


# name, parent, rest head [m], tail [m]: Anny's cmu_mb A-pose (left at +x, facing +z), rounded.
CMU_MB = expand([
    ("Hips", None, (0, 0.87, 0), (0, 0.937, -0.033)),
    ("{S}HipJoint", "Hips", (0, 0.87, 0), (0.102, 0.858, -0.003)),
    ("{Side}UpLeg", "{S}HipJoint", (0.102, 0.858, -0.003), (0.135, 0.469, 0.029)),
    ("{Side}Leg", "{Side}UpLeg", (0.135, 0.469, 0.029), (0.177, 0.071, -0.007)),
    ("{Side}Foot", "{Side}Leg", (0.177, 0.071, -0.007), (0.19, 0.024, 0.129)),
    ("{Side}ToeBase", "{Side}Foot", (0.19, 0.024, 0.129), (0.191, 0.021, 0.148)),
    ("LowerBack", "Hips", (0, 0.937, -0.033), (0, 1.081, -0.018)),
    ("Spine", "LowerBack", (0, 1.081, -0.018), (0, 1.213, -0.043)),
    ("Spine1", "Spine", (0, 1.213, -0.043), (0, 1.379, -0.003)),
    ("{Side}Shoulder", "Spine1", (0.022, 1.312, 0.015), (0.162, 1.287, 0.006)),
    ("{Side}Arm", "{Side}Shoulder", (0.162, 1.287, 0.006), (0.329, 1.098, 0.01)),
    ("{Side}ForeArm", "{Side}Arm", (0.329, 1.098, 0.01), (0.446, 0.983, 0.168)),
    ("{Side}Hand", "{Side}ForeArm", (0.446, 0.983, 0.168), (0.456, 0.968, 0.195)),
    ("{S}Thumb", "{Side}Hand", (0.447, 0.976, 0.212), (0.426, 0.968, 0.233)),
    ("{Side}FingerBase", "{Side}Hand", (0.456, 0.968, 0.195), (0.473, 0.945, 0.262)),
    ("{Side}HandFinger1", "{Side}FingerBase", (0.473, 0.945, 0.262), (0.476, 0.931, 0.283)),
    ("Neck", "Spine1", (0, 1.379, -0.003), (-0.001, 1.43, 0.017)),
    ("Neck1", "Neck", (-0.001, 1.43, 0.017), (0, 1.476, 0.031)),
    ("Head", "Neck1", (0, 1.476, 0.031), (0, 1.622, 0.026)),
])  # fmt: skip


def cmu_mb_rig() -> Rig:
    names = [r[0] for r in CMU_MB]
    parents = np.int32([names.index(r[1]) if r[1] else -1 for r in CMU_MB])
    rest = np.tile(np.eye(4, dtype=np.float32), (len(names), 1, 1))
    rest[:, :3, 3] = [r[2] for r in CMU_MB]
    return Rig(names, parents, rest, np.float32([r[3] for r in CMU_MB]))


RIG = cmu_mb_rig()


def bvh_text(rows, frames: int = 2) -> str:
    """A BVH file of ``rows`` ``(name, parent, OFFSET)`` (the first is the root): ZYX rotation channels,
    6 channels on the root, an End Site on every leaf, ``frames`` zero frames."""
    kids: dict = {}
    for name, parent, off in rows:
        kids.setdefault(parent, []).append((name, off))
    lines = ["HIERARCHY"]

    def emit(name, off, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'JOINT' if depth else 'ROOT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]:.5f} {off[1]:.5f} {off[2]:.5f}")
        rot = "Zrotation Yrotation Xrotation"
        lines.append(f"{pad}  CHANNELS " + (f"6 Xposition Yposition Zposition {rot}" if depth == 0 else f"3 {rot}"))
        for k, o in kids.get(name, []):
            emit(k, o, depth + 1)
        if name not in kids:
            end = np.asarray(off, float) * 0.4 if np.linalg.norm(off) > 0 else np.array([0.0, 0.02, 0.0])
            offset = f"{pad}    OFFSET {end[0]:.5f} {end[1]:.5f} {end[2]:.5f}"
            lines.extend([f"{pad}  End Site", f"{pad}  {{", offset, f"{pad}  }}"])
        lines.append(pad + "}")

    emit(rows[0][0], rows[0][2], 0)
    channels = 6 + 3 * (len(rows) - 1)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"] + [" ".join(["0"] * channels)] * frames
    return "\n".join(lines) + "\n"


def load(tmp_path, rows, name="clip.bvh"):
    path = tmp_path / name
    path.write_text(bvh_text(rows))
    return read_bvh(path)


# ------------------------------------------------------------------------------------------------
# (a) Hand-made hierarchies in each naming, their natural structure
# ------------------------------------------------------------------------------------------------

# Offsets in cm-like units, y up, left at +x, facing +z.
SYNTHETIC = {
    "cmu": (
        expand([
            ("Hips", None, (0, 17.5, 0)), ("{S}HipJoint", "Hips", (0, 0, 0)),
            ("{Side}UpLeg", "{S}HipJoint", (1.66, -1.8, 0.62)), ("{Side}Leg", "{Side}UpLeg", (2.6, -7.14, 0)),
            ("{Side}Foot", "{Side}Leg", (2.49, -6.85, 0)), ("{Side}ToeBase", "{Side}Foot", (0.2, -0.54, 2.15)),
            ("LowerBack", "Hips", (0, 0, 0)), ("Spine", "LowerBack", (0.03, 2.04, -0.19)),
            ("Spine1", "Spine", (0.06, 2.05, -0.04)), ("Neck", "Spine1", (0, 0, 0)), ("Neck1", "Neck", (-0.05, 1.75, 0.17)),
            ("Head", "Neck1", (0.1, 1.76, -0.12)), ("{Side}Shoulder", "Spine1", (0, 0, 0)),
            ("{Side}Arm", "{Side}Shoulder", (3.36, 1.2, -0.31)), ("{Side}ForeArm", "{Side}Arm", (4.98, 0, 0)),
            ("{Side}Hand", "{Side}ForeArm", (3.48, 0, 0)), ("{Side}FingerBase", "{Side}Hand", (0, 0, 0)),
            ("{Side}HandIndex1", "{Side}FingerBase", (0.72, 0, 0)), ("{S}Thumb", "{Side}Hand", (0, 0, 0)),
        ]),
        CMU_TO_ANNY_CMU_MB,
    ),
    # The CMU "ASF-converted" naming of Xsens-style exports: Chest..Chest4, LeftCollar, LeftShoulder = upper arm.
    "cmu_asf_bvh": (
        expand([
            ("Hips", None, (0, 90, 0)), ("Chest", "Hips", (0, 10.68, 0.01)), ("Chest2", "Chest", (0, 10.49, -0.01)),
            ("Chest3", "Chest2", (0, 9.48, 0)), ("Chest4", "Chest3", (0, 9.48, 0)), ("Neck", "Chest4", (0, 13.54, 0)),
            ("Head", "Neck", (0, 8.82, -0.03)), ("{Side}Collar", "Chest4", (3.01, 7.55, 0)),
            ("{Side}Shoulder", "{Side}Collar", (13.68, 0, 0)), ("{Side}Elbow", "{Side}Shoulder", (30.78, 0, 0)),
            ("{Side}Wrist", "{Side}Elbow", (25.16, 0, 0)), ("{Side}Hip", "Hips", (8.19, 0.01, 0)),
            ("{Side}Knee", "{Side}Hip", (0, -42.47, 0)), ("{Side}Ankle", "{Side}Knee", (0, -41.47, 0)),
            ("{Side}Toe", "{Side}Ankle", (0, -7.35, 16.71)),
        ]),
        expand_map([
            ("Hips", "Hips"), ("Chest", "LowerBack"), ("Chest3", "Spine"), ("Chest4", "Spine1"), ("Neck", "Neck"),
            ("Head", "Head"), ("{Side}Collar", "{Side}Shoulder"), ("{Side}Shoulder", "{Side}Arm"),
            ("{Side}Elbow", "{Side}ForeArm"), ("{Side}Wrist", "{Side}Hand"), ("{Side}Hip", "{Side}UpLeg"),
            ("{Side}Knee", "{Side}Leg"), ("{Side}Ankle", "{Side}Foot"), ("{Side}Toe", "{Side}ToeBase"),
        ]),
    ),
    "mixamo": (
        expand([
            ("mixamorig:Hips", None, (0, 100, 0)), ("mixamorig:Spine", "mixamorig:Hips", (0, 10, 0)),
            ("mixamorig:Spine1", "mixamorig:Spine", (0, 12, 0)), ("mixamorig:Spine2", "mixamorig:Spine1", (0, 13, 0)),
            ("mixamorig:Neck", "mixamorig:Spine2", (0, 15, 0)), ("mixamorig:Head", "mixamorig:Neck", (0, 10, 0)),
            ("mixamorig:HeadTop_End", "mixamorig:Head", (0, 18, 0)),
            ("mixamorig:{Side}Shoulder", "mixamorig:Spine2", (6, 10, 0)),
            ("mixamorig:{Side}Arm", "mixamorig:{Side}Shoulder", (12, 0, 0)),
            ("mixamorig:{Side}ForeArm", "mixamorig:{Side}Arm", (28, 0, 0)),
            ("mixamorig:{Side}Hand", "mixamorig:{Side}ForeArm", (25, 0, 0)),
            ("mixamorig:{Side}HandThumb1", "mixamorig:{Side}Hand", (3, 0, 3)),
            ("mixamorig:{Side}HandThumb2", "mixamorig:{Side}HandThumb1", (3, 0, 0)),
            ("mixamorig:{Side}HandIndex1", "mixamorig:{Side}Hand", (9, 0, 2)),
            ("mixamorig:{Side}HandIndex2", "mixamorig:{Side}HandIndex1", (3, 0, 0)),
            ("mixamorig:{Side}HandMiddle1", "mixamorig:{Side}Hand", (9, 0, 0)),
            ("mixamorig:{Side}UpLeg", "mixamorig:Hips", (9, -5, 0)),
            ("mixamorig:{Side}Leg", "mixamorig:{Side}UpLeg", (0, -42, 0)),
            ("mixamorig:{Side}Foot", "mixamorig:{Side}Leg", (0, -42, 0)),
            ("mixamorig:{Side}ToeBase", "mixamorig:{Side}Foot", (0, -7, 14)),
            ("mixamorig:{Side}Toe_End", "mixamorig:{Side}ToeBase", (0, 0, 6)),
        ]),
        expand_map([
            ("mixamorig:Hips", "Hips"), ("mixamorig:Spine", "LowerBack"), ("mixamorig:Spine1", "Spine"),
            ("mixamorig:Spine2", "Spine1"), ("mixamorig:Neck", "Neck"), ("mixamorig:Head", "Head"),
            *[(f"mixamorig:{{Side}}{n}", f"{{Side}}{n}") for n in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg",
                                                                  "Foot", "ToeBase")],
            ("mixamorig:{Side}HandThumb1", "{S}Thumb"), ("mixamorig:{Side}HandIndex1", "{Side}HandFinger1"),
        ]),
    ),
    "smpl": (
        expand([
            ("pelvis", None, (0, 0.95, 0)), ("{side}_hip", "pelvis", (0.06, -0.09, 0)),
            ("{side}_knee", "{side}_hip", (0.04, -0.38, 0)), ("{side}_ankle", "{side}_knee", (-0.01, -0.4, -0.04)),
            ("{side}_foot", "{side}_ankle", (0.02, -0.05, 0.12)), ("spine1", "pelvis", (0, 0.11, -0.02)),
            ("spine2", "spine1", (0, 0.13, 0.01)), ("spine3", "spine2", (0, 0.05, 0)), ("neck", "spine3", (0, 0.21, -0.03)),
            ("head", "neck", (0, 0.09, 0.05)), ("{side}_collar", "spine3", (0.07, 0.11, -0.03)),
            ("{side}_shoulder", "{side}_collar", (0.12, 0.04, -0.01)), ("{side}_elbow", "{side}_shoulder", (0.26, 0, 0)),
            ("{side}_wrist", "{side}_elbow", (0.25, 0, 0)), ("{side}_hand", "{side}_wrist", (0.08, -0.01, 0)),
        ]),
        expand_map([
            ("pelvis", "Hips"), ("{side}_hip", "{Side}UpLeg"), ("{side}_knee", "{Side}Leg"), ("{side}_ankle", "{Side}Foot"),
            ("{side}_foot", "{Side}ToeBase"), ("spine1", "LowerBack"), ("spine2", "Spine"), ("spine3", "Spine1"),
            ("neck", "Neck"), ("head", "Head"), ("{side}_collar", "{Side}Shoulder"), ("{side}_shoulder", "{Side}Arm"),
            ("{side}_elbow", "{Side}ForeArm"), ("{side}_wrist", "{Side}Hand"), ("{side}_hand", "{Side}FingerBase"),
        ]),
    ),
    # 3ds Max Biped: names with spaces, thighs under the spine, clavicles under the neck, Finger0 = thumb.
    "biped": (
        expand([
            ("Bip01", None, (0, 95, 0)), ("Bip01 Pelvis", "Bip01", (0, 0, 0)), ("Bip01 Spine", "Bip01 Pelvis", (0, 8, 0)),
            ("Bip01 {S} Thigh", "Bip01 Spine", (9, -8, 0)), ("Bip01 {S} Calf", "Bip01 {S} Thigh", (0, -42, 0)),
            ("Bip01 {S} Foot", "Bip01 {S} Calf", (0, -42, 0)), ("Bip01 {S} Toe0", "Bip01 {S} Foot", (0, -7, 14)),
            ("Bip01 Spine1", "Bip01 Spine", (0, 12, 0)), ("Bip01 Spine2", "Bip01 Spine1", (0, 12, 0)),
            ("Bip01 Neck", "Bip01 Spine2", (0, 14, 0)), ("Bip01 Head", "Bip01 Neck", (0, 9, 0)),
            ("Bip01 HeadNub", "Bip01 Head", (0, 18, 0)), ("Bip01 {S} Clavicle", "Bip01 Neck", (3, 0, 0)),
            ("Bip01 {S} UpperArm", "Bip01 {S} Clavicle", (14, -2, 0)),
            ("Bip01 {S} Forearm", "Bip01 {S} UpperArm", (28, 0, 0)), ("Bip01 {S} Hand", "Bip01 {S} Forearm", (25, 0, 0)),
            ("Bip01 {S} Finger0", "Bip01 {S} Hand", (3, 0, 4)), ("Bip01 {S} Finger1", "Bip01 {S} Hand", (9, 0, 2)),
            ("Bip01 {S} Finger11", "Bip01 {S} Finger1", (3, 0, 0)), ("Bip01 {S} Finger2", "Bip01 {S} Hand", (9, 0, 0)),
        ]),
        expand_map([
            ("Bip01 Pelvis", "Hips"), ("Bip01 Spine", "LowerBack"), ("Bip01 Spine1", "Spine"), ("Bip01 Spine2", "Spine1"),
            ("Bip01 Neck", "Neck"), ("Bip01 Head", "Head"), ("Bip01 {S} Clavicle", "{Side}Shoulder"),
            ("Bip01 {S} UpperArm", "{Side}Arm"), ("Bip01 {S} Forearm", "{Side}ForeArm"), ("Bip01 {S} Hand", "{Side}Hand"),
            ("Bip01 {S} Finger0", "{S}Thumb"), ("Bip01 {S} Finger1", "{Side}HandFinger1"),
            ("Bip01 {S} Thigh", "{Side}UpLeg"), ("Bip01 {S} Calf", "{Side}Leg"), ("Bip01 {S} Foot", "{Side}Foot"),
            ("Bip01 {S} Toe0", "{Side}ToeBase"),
        ]),
    ),
    # Unreal mannequin: a root at the ground, twist joints.
    "unreal": (
        expand([
            ("root", None, (0, 0, 0)), ("pelvis", "root", (0, 95, 0)), ("spine_01", "pelvis", (0, 10, 0)),
            ("spine_02", "spine_01", (0, 12, 0)), ("spine_03", "spine_02", (0, 12, 0)), ("neck_01", "spine_03", (0, 15, 0)),
            ("head", "neck_01", (0, 9, 0)), ("clavicle_{s}", "spine_03", (3, 12, 0)),
            ("upperarm_{s}", "clavicle_{s}", (14, 0, 0)), ("upperarm_twist_01_{s}", "upperarm_{s}", (10, 0, 0)),
            ("lowerarm_{s}", "upperarm_{s}", (28, 0, 0)), ("hand_{s}", "lowerarm_{s}", (25, 0, 0)),
            ("thumb_01_{s}", "hand_{s}", (3, 0, 3)), ("index_01_{s}", "hand_{s}", (9, 0, 2)),
            ("middle_01_{s}", "hand_{s}", (9, 0, 0)), ("thigh_{s}", "pelvis", (9, -5, 0)),
            ("calf_{s}", "thigh_{s}", (0, -42, 0)), ("foot_{s}", "calf_{s}", (0, -42, 0)), ("ball_{s}", "foot_{s}", (0, -7, 14)),
        ]),
        expand_map([
            ("pelvis", "Hips"), ("spine_01", "LowerBack"), ("spine_02", "Spine"), ("spine_03", "Spine1"),
            ("neck_01", "Neck"), ("head", "Head"), ("clavicle_{s}", "{Side}Shoulder"), ("upperarm_{s}", "{Side}Arm"),
            ("lowerarm_{s}", "{Side}ForeArm"), ("hand_{s}", "{Side}Hand"), ("thumb_01_{s}", "{S}Thumb"),
            ("index_01_{s}", "{Side}HandFinger1"), ("thigh_{s}", "{Side}UpLeg"), ("calf_{s}", "{Side}Leg"),
            ("foot_{s}", "{Side}Foot"), ("ball_{s}", "{Side}ToeBase"),
        ]),
    ),
}


@pytest.mark.parametrize("naming", list(SYNTHETIC))
def test_synthetic_hierarchy_in_each_naming(tmp_path, naming):
    rows, expected = SYNTHETIC[naming]
    clip = load(tmp_path, rows)
    m = match_joints(clip, RIG)
    assert m.naming == naming
    for bvh_joint, rig_joint in expected.items():
        assert m.joint_map.get(bvh_joint) == rig_joint, (bvh_joint, m.joint_map.get(bvh_joint), rig_joint)
    assert m.joint_map == expected, sorted(set(m.joint_map.items()) ^ set(expected.items()))
    assert set(m.unmatched_source) == set(clip.joint_names) - set(expected)
    assert set(m.unmatched_rig) == set(RIG.joint_names) - set(expected.values())
    assert m.important_unmatched == [], "only hip sockets, Neck1, finger joints may stay unmatched"
    # Each such clip retargets without a map; unmatched rig joints follow their parents.
    motion = retarget_bvh(clip, RIG, start_frame=0, ground="none")
    assert motion.meta["joint_map"] == expected and motion.meta["joint_naming"] == naming
    s = motion.transforms
    for name in m.unmatched_rig:
        j = RIG.index(name)
        np.testing.assert_allclose(s[:, j, :3, :3], s[:, RIG.parents[j], :3, :3], atol=1e-6, err_msg=name)


def test_ambiguous_names_resolved_by_the_chain(tmp_path):
    """``LeftShoulder``: clavicle in CMU/Mixamo, upper arm in SMPL and the ASF conversions; SMPL's
    ``left_foot`` is the toe, ``left_hand`` the joint past the wrist."""
    assert parse_joint_name("left_shoulder") == ("L", ("clavicle", "upper_arm"))
    assert parse_joint_name("mixamorig1:RightHandIndex1") == ("R", ("finger",))
    assert parse_joint_name("lhand") == ("L", ("hand", "finger_base"))
    assert parse_joint_name("Bip01 R Finger0") == ("R", ("thumb",))
    assert parse_joint_name("mixamorig:HeadTop_End") == ("", ())
    smpl = match_joints(load(tmp_path, SYNTHETIC["smpl"][0]), RIG)
    assert smpl.how["pelvis"] == "name" and smpl.how["left_knee"] == "name"
    assert smpl.how["left_shoulder"] == smpl.how["left_foot"] == smpl.how["left_hand"] == "hierarchy"
    # Without a collar the same "LeftShoulder" is the upper arm: its child is the elbow.
    rows = [r for r in SYNTHETIC["cmu_asf_bvh"][0] if "Collar" not in r[0]]
    rows = [(n, "Chest4" if p and "Collar" in p else p, o) for n, p, o in rows]
    m = match_joints(load(tmp_path, rows, "nocollar.bvh"), RIG)
    assert m.joint_map["LeftShoulder"] == "LeftArm" and m.joint_map["RightElbow"] == "RightForeArm"
    assert "LeftShoulder" not in m.joint_map.values()


@pytest.mark.parametrize("turn", [False, True])
def test_sides_from_the_geometry(tmp_path, turn):
    """Names without a side (Blender's ``Thigh`` / ``Thigh.001``): the side is the sign along the lateral
    axis, which comes from the toes' direction, so a skeleton facing -z (left at -x) is read alike."""
    rows = []
    for name, parent, off in SYNTHETIC["mixamo"][0]:
        name, parent = (n and n.replace("mixamorig:", "") for n in (name, parent))
        rows.append((name, parent, off))
    plain = {}
    for side, suffix in (("Left", ""), ("Right", ".001")):
        plain.update({n: n.replace(side, "") + suffix for n, _, _ in rows if n.startswith(side)})
    rows = [(plain.get(n, n), plain.get(p, p), (-o[0], o[1], -o[2]) if turn else o) for n, p, o in rows]
    clip = load(tmp_path, rows)
    assert parse_joint_name("UpLeg.001") == ("", ("upper_leg",))
    m = match_joints(clip, RIG)
    for side, suffix in (("Left", ""), ("Right", ".001")):
        for n in ("UpLeg", "Leg", "Foot", "ToeBase", "Shoulder", "Arm", "ForeArm", "Hand"):
            assert m.joint_map[n + suffix] == side + n
            assert m.how[n + suffix] == "hierarchy"
        assert m.joint_map["HandIndex1" + suffix] == side + "HandFinger1"
    assert m.joint_map["Hips"] == "Hips" and m.joint_map["Spine2"] == "Spine1"


# ------------------------------------------------------------------------------------------------
# (b) The real CMU clips renamed to the other namings
# ------------------------------------------------------------------------------------------------

RENAMES = {
    "cmu_asf": {"Hips": "root", "{S}HipJoint": "{s}hipjoint", "{Side}UpLeg": "{s}femur", "{Side}Leg": "{s}tibia",
                "{Side}Foot": "{s}foot", "{Side}ToeBase": "{s}toes", "LowerBack": "lowerback", "Spine": "upperback",
                "Spine1": "thorax", "Neck": "lowerneck", "Neck1": "upperneck", "Head": "head",
                "{Side}Shoulder": "{s}clavicle", "{Side}Arm": "{s}humerus", "{Side}ForeArm": "{s}radius",
                "{Side}Hand": "{s}wrist", "{Side}FingerBase": "{s}hand", "{Side}HandIndex1": "{s}fingers",
                "{S}Thumb": "{s}thumb"},
    "cmu_asf_bvh": {"Hips": "Hips", "{S}HipJoint": "{S}HipJoint", "{Side}UpLeg": "{Side}Hip", "{Side}Leg": "{Side}Knee",
                    "{Side}Foot": "{Side}Ankle", "{Side}ToeBase": "{Side}Toe", "LowerBack": "lowerback", "Spine": "Chest",
                    "Spine1": "Chest2", "Neck": "lowerneck", "Neck1": "Neck", "Head": "Head",
                    "{Side}Shoulder": "{Side}Collar", "{Side}Arm": "{Side}Shoulder", "{Side}ForeArm": "{Side}Elbow",
                    "{Side}Hand": "{Side}Wrist", "{Side}FingerBase": "{s}hand", "{Side}HandIndex1": "{S}Fingers",
                    "{S}Thumb": "{S}Thumb"},
    "mixamo": {**{k: "mixamorig:" + k for k in ("Hips", "{Side}UpLeg", "{Side}Leg", "{Side}Foot", "{Side}ToeBase", "Neck",
                                                 "Neck1", "Head", "{Side}Shoulder", "{Side}Arm", "{Side}ForeArm",
                                                 "{Side}Hand", "{Side}HandIndex1")},
               "{S}HipJoint": "mixamorig:{Side}HipJoint", "LowerBack": "mixamorig:Spine", "Spine": "mixamorig:Spine1",
               "Spine1": "mixamorig:Spine2", "{Side}FingerBase": "mixamorig:{Side}HandFingerBase",
               "{S}Thumb": "mixamorig:{Side}HandThumb1"},
    "smpl": {"Hips": "pelvis", "{S}HipJoint": "{side}_hip_joint", "{Side}UpLeg": "{side}_hip", "{Side}Leg": "{side}_knee",
             "{Side}Foot": "{side}_ankle", "{Side}ToeBase": "{side}_foot", "LowerBack": "spine1", "Spine": "spine2",
             "Spine1": "spine3", "Neck": "neck", "Neck1": "neck2", "Head": "head", "{Side}Shoulder": "{side}_collar",
             "{Side}Arm": "{side}_shoulder", "{Side}ForeArm": "{side}_elbow", "{Side}Hand": "{side}_wrist",
             "{Side}FingerBase": "{side}_hand", "{Side}HandIndex1": "{side}_index1", "{S}Thumb": "{side}_thumb1"},
}
CLIPS = ("02_01_walk.bvh", "01_01_forward_jumps.bvh")


def rename_table(naming: str) -> dict[str, str]:
    return expand_map(RENAMES[naming].items())


def renamed_copy(src, dst, table: dict[str, str]):
    """``src`` with the joint names of its ROOT / JOINT lines replaced through ``table``, written to ``dst``."""
    text = src.read_bytes().decode()
    out = re.sub(r"(?m)^(\s*(?:ROOT|JOINT)\s+)(\S+)", lambda mo: mo.group(1) + table[mo.group(2)], text)
    dst.write_bytes(out.encode())
    return dst


@pytest.fixture(scope="module")
def originals(shared_data):
    """Per clip: the parsed original and its retarget with the shipped map (30 fps)."""
    out = {}
    for name in CLIPS:
        path = shared_data / "bvh" / name
        if not path.is_file():
            pytest.skip(f"real clip {path} is absent")
        clip = read_bvh(path)
        out[name] = (path, clip, retarget_bvh(clip, RIG, fps=30))
    return out


def test_rename_tables_cover_the_cmu_skeleton():
    for naming in RENAMES:
        table = rename_table(naming)
        assert set(table) == set(CMU_TO_ANNY_CMU_MB), naming
        assert len(set(table.values())) == len(table), naming


@pytest.mark.parametrize("clip_name", CLIPS)
@pytest.mark.parametrize("naming", list(RENAMES))
def test_renamed_real_clip_recovers_the_shipped_map(tmp_path, originals, clip_name, naming):
    path, clip, shipped = originals[clip_name]
    assert shipped.meta["joint_naming"] == "cmu" and shipped.meta["joint_map"] == CMU_TO_ANNY_CMU_MB
    table = rename_table(naming)
    renamed = read_bvh(renamed_copy(path, tmp_path / clip_name, table))
    m = match_joints(renamed, RIG)
    expected = {table[k]: v for k, v in CMU_TO_ANNY_CMU_MB.items()}
    assert m.naming == naming
    assert m.joint_map == expected, sorted(set(m.joint_map.items()) ^ set(expected.items()))
    assert m.unmatched_rig == [] and m.unmatched_source == []
    motion = retarget_bvh(renamed, RIG, fps=30)
    assert motion.meta["joint_naming"] == naming and motion.meta["joint_map"] == expected
    np.testing.assert_allclose(motion.transforms, shipped.transforms, rtol=0, atol=1e-6)


def test_shipped_map_kept_when_the_names_fit(originals):
    path, clip, shipped = originals["02_01_walk.bvh"]
    joint_map, naming, unmatched = resolve_joint_map(clip, RIG)
    assert joint_map == CMU_TO_ANNY_CMU_MB and naming == "cmu" and unmatched == []
    # The matcher alone finds the same map on the CMU names.
    assert match_joints(clip, RIG).joint_map == CMU_TO_ANNY_CMU_MB
    explicit = retarget_bvh(clip, RIG, CMU_TO_ANNY_CMU_MB, fps=30, required=list(RIG.joint_names))
    assert np.array_equal(explicit.transforms, shipped.transforms)


# ------------------------------------------------------------------------------------------------
# (c) Unknown namings: the warning, the suggestion, the error; the logged and recorded map
# ------------------------------------------------------------------------------------------------

GERMAN = expand([
    ("Becken", None, (0, 95, 0)), ("Ruecken", "Becken", (0, 12, 0)), ("Brust", "Ruecken", (0, 25, 0)),
    ("Hals", "Brust", (0, 15, 0)), ("Kopf", "Hals", (0, 10, 0)), ("Schluesselbein_{S}", "Brust", (6, 10, 0)),
    ("Oberarm_{S}", "Schluesselbein_{S}", (12, 0, 0)), ("Unterarm_{S}", "Oberarm_{S}", (28, 0, 0)),
    ("Hand_{S}", "Unterarm_{S}", (25, 0, 0)), ("Oberschenkel_{S}", "Becken", (9, -5, 0)),
    ("Unterschenkel_{S}", "Oberschenkel_{S}", (0, -42, 0)), ("Fuss_{S}", "Unterschenkel_{S}", (0, -42, 0)),
    ("Zehen_{S}", "Fuss_{S}", (0, -7, 14)),
])  # fmt: skip


def test_unknown_naming_warns_with_a_suggested_joint_map(tmp_path, caplog):
    yaml = pytest.importorskip("yaml")
    clip = load(tmp_path, GERMAN)
    m = match_joints(clip, RIG)
    assert m.naming == "generic"
    assert m.joint_map["Becken"] == "Hips" and m.how["Becken"] == "hierarchy", "three children: the pelvis"
    assert m.joint_map["Hand_L"] == "LeftHand" and m.how["Hand_L"] == "name"
    for n in ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightArm", "RightForeArm", "Head"):
        assert n in m.important_unmatched
    with caplog.at_level(logging.WARNING, logger="gaussians.motion.retarget"):
        motion = retarget_bvh(clip, RIG, start_frame=0, translation_scale=1.0)  # no leg joint: k from the scale
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    text = warnings[0]
    assert str(clip.source) in text and "motion.joint_map" in text and "'LeftUpLeg'" in text and "Oberschenkel_L" in text
    snippet = text[text.index("motion:"):]
    assert '"Oberschenkel_L": "LeftUpLeg"  # guessed from the hierarchy: check' in snippet
    suggested = yaml.safe_load(snippet)["motion"]["joint_map"]
    for side in ("L", "R"):
        full = "Left" if side == "L" else "Right"
        for de, rig in (("Oberschenkel", "UpLeg"), ("Unterschenkel", "Leg"), ("Fuss", "Foot"), ("Zehen", "ToeBase"),
                        ("Schluesselbein", "Shoulder"), ("Oberarm", "Arm"), ("Unterarm", "ForeArm"), ("Hand", "Hand")):
            assert suggested[f"{de}_{side}"] == full + rig
    assert motion.meta["joint_map"] == m.joint_map
    # The suggestion works as motion.joint_map.
    assert suggested["Kopf"] == "Head", "a BVH chain ending early ends at the rig's leaf"
    fixed = retarget_bvh(clip, RIG, suggested, start_frame=0)
    assert fixed.meta["joint_naming"] == "given" and len(fixed.meta["joint_map"]) > len(m.joint_map)


def test_unmatchable_root_raises_with_the_clip_joints(tmp_path):
    rows = [("Bone", None, (0, 90, 0)), ("Bone.001", "Bone", (0, 20, 0)), ("Bone.002", "Bone.001", (0, 20, 0))]
    clip = load(tmp_path, rows)
    msg = (rf"{re.escape(str(clip.source))}: motion.joint_map must be given: no BVH joint matches the rig root 'Hips' "
           r"by name or hierarchy \(BVH joints \['Bone', 'Bone.001', 'Bone.002'\]; recognised namings \[.*'mixamo'")
    with pytest.raises(ValueError, match=msg) as info:
        retarget_bvh(clip, RIG)
    assert 'motion:\n  joint_map:\n    # "<BVH joint>": "Hips"' in str(info.value)


def test_chosen_map_logged_and_on_the_motion(tmp_path, caplog):
    rows, expected = SYNTHETIC["smpl"]
    clip = load(tmp_path, rows)
    with caplog.at_level(logging.INFO, logger="gaussians.motion.retarget"):
        motion = retarget_bvh(clip, RIG, start_frame=0)
    lines = [r.getMessage() for r in caplog.records if "joint map (smpl)" in r.getMessage()]
    assert len(lines) == 1 and "\n" not in lines[0] and "left_hip->LeftUpLeg" in lines[0]
    assert motion.meta["joint_map"] == expected
    assert motion.meta["joint_naming"] == "smpl"
    assert motion.meta["unmatched_rig"] == [n for n in RIG.joint_names if n not in expected.values()]


def test_scene_keeps_the_joint_map_through_its_file(tmp_path):
    """The prepared scene carries each avatar's joint map (for metrics.json), also after save / load (cache hits)."""
    from pipeline.config import config_from_dict
    from pipeline.scene import load_scene, save_scene
    from pipeline.scene_build import prepare_scene

    path = tmp_path / "clip.bvh"
    path.write_text(bvh_text(SYNTHETIC["mixamo"][0]))
    cfg = config_from_dict({"avatars": [{"avatar": {"num_gaussians": 1500}, "motion": {"type": "bvh", "path": str(path),
                                                                                   "params": {"start_frame": 0}}},
                                        {"avatar": {"num_gaussians": 1500, "position_m": [1.5, 0.0, 0.0]},
                                         "motion": {"name": "idle"}}],
                            "objects": [], "sim": {"frames": 2, "dx_m": 0.06}})
    scene = prepare_scene(cfg)
    jm = scene.avatars[0].provenance["motion_joint_map"]
    assert jm["naming"] == "mixamo" and jm["joint_map"] == SYNTHETIC["mixamo"][1]
    assert "motion_joint_map" not in scene.avatars[1].provenance
    again = load_scene(save_scene(tmp_path / "scene.npz", scene))
    assert again.avatars[0].provenance == scene.avatars[0].provenance


def test_renamed_walk_on_the_anny_rig(tmp_path, originals, avatar):
    """The same on Anny's own cmu_mb rig: SMPL-named walk == the CMU walk with the shipped map."""
    path, clip, _ = originals["02_01_walk.bvh"]
    table = rename_table("smpl")
    renamed = read_bvh(renamed_copy(path, tmp_path / "walk_smpl.bvh", table))
    motion = retarget_bvh(renamed, avatar.rig, fps=30)
    assert motion.meta["joint_map"] == {table[k]: v for k, v in CMU_TO_ANNY_CMU_MB.items()}
    np.testing.assert_allclose(motion.transforms, retarget_bvh(clip, avatar.rig, fps=30).transforms, rtol=0, atol=1e-6)
