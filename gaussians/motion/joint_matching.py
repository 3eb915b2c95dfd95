"""Automatic BVH -> rig joint maps from joint names and the skeleton's hierarchy (NumPy only).

Both skeletons (the clip's and the rig's) are labelled the same way, then joints with the same
label are paired:

1. **Names.** A name is normalised: namespace prefixes (``mixamorig:``, ``mixamorig1:``,
   ``Character1:``, ``Bip01 ``) are dropped, camelCase and separators split it into lower-case
   tokens, side tokens (``Left``/``Right``, ``L``/``R``, ``l_``/``_r``, a glued ``l``/``r`` as in
   ``lhand``) give the side, digits are kept apart. The rest, joined, is looked up in a synonym
   table (CMU, CMU ASF and its BVH conversions, Mixamo, SMPL/SMPL-X, 3ds Max Biped, Unreal, DAZ and
   generic words) giving candidate *roles*, preferred first: ``pelvis``, ``spine``, ``neck``,
   ``head``; per side ``hip_socket`` (CMU ``LHipJoint``), ``upper_leg``, ``lower_leg``, ``foot``
   (the ankle), ``toe``, ``clavicle``, ``upper_arm``, ``forearm``, ``hand`` (the wrist),
   ``finger_base``, ``finger`` (the first joint of one finger, the index preferred), ``thumb``.
   Words naming other fingers, eyes, twist or end joints are ignored.
2. **Hierarchy.** Names that are ambiguous get several candidates (``LeftShoulder`` is the
   clavicle in CMU and Mixamo naming but the upper arm in SMPL and the ASF conversions; SMPL's
   ``left_foot`` is the toe, ``left_hand`` the joint past the wrist). Per side and limb the roles
   are assigned along one parent -> child chain in limb order (``clavicle, upper_arm, forearm,
   hand, finger_base, finger``; ``hip_socket, upper_leg, lower_leg, foot, toe``), choosing the
   assignment with the most joints, then the most parent -> child pairs with consecutive roles (a
   clavicle's child is the upper arm), then the preferred candidates. A limb joint without a side
   in its name takes its limb ancestor's side, else the sign of its subtree's rest position along
   the skeleton's lateral axis (left - right of the sided names, else from the toes' direction,
   else +x: BVH and the rig face +z with their left at +x). The pelvis is the shallowest joint named
   so (else the common ancestor of the legs, else the first joint with three children); the head
   the shallowest one named so. The joints between them are the spine chain: ``spine`` up to the
   first one named neck (else up to the joint the arms branch from), ``neck`` after it. Spine and
   neck chains of different lengths map by relative position along the chain (first to first,
   last to last); the extra joints stay unmapped.

Unmapped rig joints follow their parent when retargeting. ``JointMatch.important_unmatched`` names
the unmapped rig joints that matter (pelvis, head, the whole spine, upper/lower leg, foot, upper
arm, forearm, hand), ``JointMatch.suggestion`` writes a ``motion.joint_map`` YAML snippet with the
found pairs and guesses for the rest (top-down, the unmatched child of a matched parent whose rest
subtree points the same way).

Positions are the rest poses: the BVH's zero-rotation pose (OFFSETs chained) and the rig's heads;
both y up.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

import numpy as np

from gaussians.core.types import Rig
from gaussians.motion.bvh import BvhClip

__all__ = ["JointMatch", "match_joints", "parse_joint_name", "NAMINGS", "ROLES"]

LEG = ("hip_socket", "upper_leg", "lower_leg", "foot", "toe")
ARM = ("clavicle", "upper_arm", "forearm", "hand", "finger_base", "finger")
CENTRE = ("pelvis", "spine", "neck", "head")
#: Every role a joint can be given (``thumb`` is assigned apart from the arm chain).
ROLES = CENTRE + LEG + ARM + ("thumb",)
#: Roles whose unmapped rig joints are reported (``spine``: only when no spine joint is mapped).
IMPORTANT = ("pelvis", "head", "spine", "upper_leg", "lower_leg", "foot", "upper_arm", "forearm", "hand")

_P, _S, _N, _H = ("pelvis",), ("spine",), ("neck",), ("head",)
# Normalised word (tokens without side and digits, joined) -> candidate roles, preferred first.
_WORDS: dict[str, tuple[str, ...]] = {
    **dict.fromkeys(["hips", "pelvis", "root", "hipcenter", "hipscenter"], _P),
    **dict.fromkeys(["spine", "chest", "upperchest", "chestupper", "back", "lowerback", "upperback", "midback",
                     "thorax", "torso", "abdomen", "abdomenlower", "abdomenupper", "abdomen2", "waist", "spinelower",
                     "spineupper", "spinemid", "spinemiddle"], _S),
    **dict.fromkeys(["neck", "lowerneck", "upperneck", "necklower", "neckupper"], _N),
    **dict.fromkeys(["head"], _H),
    **dict.fromkeys(["hipjoint", "buttock", "hipsocket", "pelvisside"], ("hip_socket",)),
    "hip": ("upper_leg", "hip_socket"),  # sided; an unsided "hip" is the pelvis (DAZ)
    **dict.fromkeys(["upleg", "upperleg", "legupper", "thigh", "femur", "thighbend"], ("upper_leg",)),
    **dict.fromkeys(["leg", "lowerleg", "leglower", "knee", "shin", "calf", "tibia", "shinbend"], ("lower_leg",)),
    "foot": ("foot", "toe"),
    **dict.fromkeys(["ankle", "talus"], ("foot",)),
    **dict.fromkeys(["toe", "toes", "toebase", "ball", "football", "forefoot"], ("toe",)),
    "shoulder": ("clavicle", "upper_arm"),
    **dict.fromkeys(["collar", "clavicle", "clav", "collarbone", "scapula"], ("clavicle",)),
    **dict.fromkeys(["arm", "upperarm", "armupper", "humerus", "shldr", "shldrbend", "shoulderbend"], ("upper_arm",)),
    **dict.fromkeys(["forearm", "lowerarm", "armlower", "elbow", "radius", "ulna", "forearmbend"], ("forearm",)),
    "hand": ("hand", "finger_base"),
    **dict.fromkeys(["wrist"], ("hand",)),
    **dict.fromkeys(["fingerbase", "handfingerbase", "palm", "metacarpal", "carpal", "handbase"], ("finger_base",)),
    **dict.fromkeys(["finger", "fingers", "handfinger", "index", "handindex", "indexfinger", "fingerindex",
                     "findex"], ("finger",)),
    **dict.fromkeys(["thumb", "handthumb", "fingerthumb", "thumbfinger"], ("thumb",)),
}
# Words and tokens of joints that are recognised but never mapped.
_IGNORED_WORDS = {"middle", "ring", "pinky", "little", "handmiddle", "handring", "handpinky", "handlittle", "mid",
                  "eye", "eyes", "jaw", "tongue", "nose", "ear", "reference", "armature", "trajectory", "hair"}
_IGNORED_TOKENS = {"end", "nub", "site", "top", "tip", "twist", "roll", "dummy", "helper", "ik", "target", "pole",
                   "null", "effector", "eye", "smplhf"}
_SIDES = {"left": "L", "l": "L", "right": "R", "r": "R"}
_NAMESPACE = re.compile(r"^.*[:|]|^mixamorig\d*_", re.IGNORECASE)
_BIPED = re.compile(r"^bip0*1(?=$|[\s_])[\s_]*", re.IGNORECASE)
_CAMEL = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


def _sided(names: list[str]) -> list[str]:
    return [n.replace("{S}", s).replace("{s}", s.lower()).replace("{Side}", side).replace("{side}", side.lower())
            for n in names for s, side in (("L", "Left"), ("R", "Right"))]


_CMU_LIMBS = ["{S}HipJoint", "{Side}UpLeg", "{Side}Leg", "{Side}Foot", "{Side}ToeBase", "{Side}Shoulder", "{Side}Arm",
              "{Side}ForeArm", "{Side}Hand", "{Side}FingerBase", "{Side}HandIndex1", "{S}Thumb"]
_ASF_LIMBS = ["{s}hipjoint", "{s}femur", "{s}tibia", "{s}foot", "{s}toes", "{s}clavicle", "{s}humerus", "{s}radius",
              "{s}wrist", "{s}hand", "{s}fingers", "{s}thumb"]
_ASF_BVH_LIMBS = ["{S}HipJoint", "{Side}Hip", "{Side}Knee", "{Side}Ankle", "{Side}Toe", "{Side}Collar",
                  "{Side}Shoulder", "{Side}Elbow", "{Side}Wrist", "{s}hand", "{S}Fingers", "{s}fingers", "{S}Thumb"]
_MIXAMO_LIMBS = ["{Side}UpLeg", "{Side}Leg", "{Side}Foot", "{Side}ToeBase", "{Side}Toe_End", "{Side}Shoulder",
                 "{Side}Arm", "{Side}ForeArm", "{Side}Hand"] + [
    f"{{Side}}Hand{f}{i}" for f in ("Thumb", "Index", "Middle", "Ring", "Pinky") for i in range(1, 5)]
_SMPL_LIMBS = ["{side}_hip", "{side}_knee", "{side}_ankle", "{side}_foot", "{side}_collar", "{side}_shoulder",
               "{side}_elbow", "{side}_wrist", "{side}_hand"] + [
    f"{{side}}_{f}{i}" for f in ("index", "middle", "pinky", "ring", "thumb") for i in range(1, 4)]
_UNREAL_LIMBS = ["thigh_{s}", "calf_{s}", "foot_{s}", "ball_{s}", "clavicle_{s}", "upperarm_{s}", "lowerarm_{s}",
                 "hand_{s}"] + [
    f"{f}_0{i}_{{s}}" for f in ("thumb", "index", "middle", "ring", "pinky") for i in (1, 2, 3)]
_BIPED_LIMBS = ["Bip01 {S} Thigh", "Bip01 {S} Calf", "Bip01 {S} Foot", "Bip01 {S} Toe0", "Bip01 {S} Clavicle",
                "Bip01 {S} UpperArm", "Bip01 {S} Forearm", "Bip01 {S} Hand"] + [
    f"Bip01 {{S}} Finger{i}{k}" for i in range(5) for k in ("", "1", "2")]

#: Recognised namings: name -> the joint names typical of it (used to report which naming a clip uses;
#: the matching itself works name by name, so mixed and partial namings match too).
NAMINGS: dict[str, frozenset[str]] = {
    "cmu": frozenset(["Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head"] + _sided(_CMU_LIMBS)),
    "cmu_asf": frozenset(["root", "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head"]
                         + _sided(_ASF_LIMBS)),
    "cmu_asf_bvh": frozenset(["Hips", "lowerback", "Chest", "Chest2", "Chest3", "Chest4", "lowerneck", "Neck", "Head"]
                             + _sided(_ASF_BVH_LIMBS)),
    "mixamo": frozenset(["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End"] + _sided(_MIXAMO_LIMBS)),
    "smpl": frozenset(["pelvis", "spine1", "spine2", "spine3", "neck", "head", "jaw"] + _sided(_SMPL_LIMBS)),
    "unreal": frozenset(["root", "pelvis", "spine_01", "spine_02", "spine_03", "spine_04", "spine_05", "neck_01",
                         "neck_02", "head"] + _sided(_UNREAL_LIMBS)),
    "biped": frozenset(["Bip01", "Bip01 Pelvis", "Bip01 Spine", "Bip01 Spine1", "Bip01 Spine2", "Bip01 Spine3",
                        "Bip01 Neck", "Bip01 Head", "Bip01 HeadNub"] + _sided(_BIPED_LIMBS)),
}


# ------------------------------------------------------------------------------------------------
# Names
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Name:
    side: str  # "L", "R" or "" (from the name only)
    word: str  # normalised word, "" when nothing is left
    roles: tuple[str, ...]  # candidate roles, preferred first; () = unknown or ignored
    ignored: bool  # recognised as a joint never mapped (other fingers, eyes, end joints, ...)
    rank: int  # first number in the name (Index1 before Index2), 0 without one


def _strip(name: str) -> str:
    """``name`` without namespace prefixes (``mixamorig:``, ``Character1:``, ``Bip01 ``)."""
    return _BIPED.sub("", _NAMESPACE.sub("", name.strip()))


def _parse(name: str) -> _Name:
    tokens = [t.lower() for part in re.split(r"[\s_.\-]+", _strip(name)) for t in _CAMEL.findall(part)]
    side, digits, rest = "", [], []
    for t in tokens:
        if t in _SIDES:
            side = side or _SIDES[t]
        elif t.isdigit():
            digits.append(t)
        else:
            rest.append(t)
    word = "".join(rest)
    if word not in _WORDS and word not in _IGNORED_WORDS and not side:  # glued side: lhand, rfemur, leftarm
        for prefix in ("left", "right", "l", "r"):
            if word.startswith(prefix) and (word[len(prefix):] in _WORDS or word[len(prefix):] in _IGNORED_WORDS):
                side, word = _SIDES[prefix], word[len(prefix):]
                break
    rank = int(digits[0]) if digits else 0
    if any(t in _IGNORED_TOKENS for t in rest) or word in _IGNORED_WORDS:
        return _Name(side, word, (), True, rank)
    roles = _WORDS.get(word, ())
    if word == "finger" and digits and digits[0].startswith("0"):  # Biped: Finger0 is the thumb
        roles = ("thumb",)
    if word == "hip" and not side:
        roles = _P
    if side and roles and roles[0] in CENTRE:  # a sided pelvis/spine/head word: not a joint we know
        roles = ()
    return _Name(side, word, roles, False, rank)


def parse_joint_name(name: str) -> tuple[str, tuple[str, ...]]:
    """Side and candidate roles of a joint name, from the name alone.

    Returns:
        ``(side, roles)``: side ``"L"``, ``"R"`` or ``""`` (none in the name); the candidate roles
        (from ``ROLES``), preferred first, ``()`` for unknown or ignored names. E.g.
        ``"mixamorig:LeftUpLeg" -> ("L", ("upper_leg",))``, ``"left_shoulder" -> ("L", ("clavicle",
        "upper_arm"))``, ``"lhand" -> ("L", ("hand", "finger_base"))``.
    """
    n = _parse(name)
    return n.side, n.roles


def _detect_naming(names: list[str]) -> str:
    """The entry of ``NAMINGS`` that holds most of ``names`` (at least half), else ``"generic"``."""
    if any(re.match(r"mixamorig", n, re.IGNORECASE) for n in names):
        return "mixamo"
    if any(_BIPED.match(n) for n in names):
        return "biped"
    plain = [_NAMESPACE.sub("", n) for n in names]
    best, score = "generic", 0.0
    for naming, vocab in NAMINGS.items():
        s = sum(n in vocab for n in plain) / max(len(plain), 1)
        if s > score + 1e-12:
            best, score = naming, s
    return best if score >= 0.5 else "generic"


# ------------------------------------------------------------------------------------------------
# Labelling one skeleton
# ------------------------------------------------------------------------------------------------


@dataclass
class _Skeleton:
    """Names, parents and rest positions of one skeleton (the clip's or the rig's), and its labels."""

    names: list[str]
    parents: np.ndarray  # (J,) int, parents first
    pos: np.ndarray  # rest positions, (J, 3) float64
    parsed: list[_Name] = field(default_factory=list)
    sides: list[str] = field(default_factory=list)
    side_how: list[str] = field(default_factory=list)  # "name" or "hierarchy" per joint
    labels: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # joint -> (role, side, how)
    spine: list[int] = field(default_factory=list)
    neck: list[int] = field(default_factory=list)
    pelvis: int | None = None
    pelvis_how: str = "name"
    lateral: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        n = len(self.names)
        self.children = [[] for _ in range(n)]
        self.depth = np.zeros(n, np.int64)
        for j, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(j)
                self.depth[j] = self.depth[p] + 1
        self.parsed = [_parse(nm) for nm in self.names]
        # Subtree centroids (children after parents, so accumulate backwards).
        total = self.pos.copy()
        count = np.ones(n)
        for j in range(n - 1, -1, -1):
            p = self.parents[j]
            if p >= 0:
                total[p] += total[j]
                count[p] += count[j]
        self.centroid = total / count[:, None]

    def ancestors(self, j: int) -> list[int]:
        out = []
        while self.parents[j] >= 0:
            j = int(self.parents[j])
            out.append(j)
        return out

    def is_descendant(self, j: int, a: int) -> bool:
        return a in self.ancestors(j)


def _lateral_axis(sk: _Skeleton) -> np.ndarray:
    """Unit horizontal vector pointing to the skeleton's left: left - right of the sided names, else
    ``up x forward`` with forward from the foot to the toe joints, else +x."""
    left = [j for j, p in enumerate(sk.parsed) if p.side == "L"]
    right = [j for j, p in enumerate(sk.parsed) if p.side == "R"]
    scale = max(float(np.ptp(sk.pos, axis=0).max()), 1e-12)
    if left and right:
        d = sk.pos[left].mean(0) - sk.pos[right].mean(0)
        d[1] = 0.0
        if np.linalg.norm(d) > 1e-3 * scale:
            return d / np.linalg.norm(d)
    toes = [j for j, p in enumerate(sk.parsed) if p.roles[:1] == ("toe",) and sk.parents[j] >= 0]
    if toes:
        f = np.mean([sk.pos[j] - sk.pos[sk.parents[j]] for j in toes], axis=0)
        f[1] = 0.0
        if np.linalg.norm(f) > 1e-3 * scale:
            d = np.cross([0.0, 1.0, 0.0], f)
            return d / np.linalg.norm(d)
    return np.array([1.0, 0.0, 0.0])


def _assign_sides(sk: _Skeleton) -> None:
    """Side per joint: from the name; a limb joint without one from its nearest sided limb ancestor,
    else from its subtree's rest position along the lateral axis (relative to the root)."""
    sk.lateral = _lateral_axis(sk)
    scale = max(float(np.ptp(sk.pos, axis=0).max()), 1e-12)
    mid = float(sk.pos[0] @ sk.lateral)
    sk.sides, sk.side_how = [], []
    for j, p in enumerate(sk.parsed):
        side, how = p.side, "name"
        if not side and p.roles and p.roles[0] not in CENTRE:
            how = "hierarchy"
            for a in sk.ancestors(j):
                if sk.parsed[a].roles and sk.parsed[a].roles[0] not in CENTRE and sk.sides[a]:
                    side = sk.sides[a]
                    break
            else:
                x = float(sk.centroid[j] @ sk.lateral) - mid
                side = "L" if x > 1e-3 * scale else "R" if x < -1e-3 * scale else ""
        sk.sides.append(side)
        sk.side_how.append(how)


def _best_chain(sk: _Skeleton, side: str, roles: tuple[str, ...]) -> dict[int, str]:
    """Roles along the best parent -> child chain of ``side`` joints with candidates in ``roles``.

    Dynamic programming over the candidate joints in file order (parents first): a chain assigns
    strictly increasing roles to joints that descend from one another. Score, compared in order:
    joints assigned, parent -> child pairs with consecutive roles, preference of the candidates
    (position in the name's list), numbers in the names, depth.
    """
    cands = [j for j, p in enumerate(sk.parsed) if sk.sides[j] == side and any(r in roles for r in p.roles)]
    best: dict[tuple[int, int], tuple[tuple, tuple[int, int] | None]] = {}
    cand_set = set(cands)
    for j in cands:
        p = sk.parsed[j]
        anc = [a for a in sk.ancestors(j) if a in cand_set]
        for pref, role in enumerate(p.roles):
            if role not in roles:
                continue
            k = roles.index(role)
            own = (1, 0, -pref, -p.rank, -int(sk.depth[j]))
            choice: tuple[tuple, tuple[int, int] | None] = (own, None)
            for a in anc:
                for ka in range(k):
                    if (a, ka) not in best:
                        continue
                    prev = best[(a, ka)][0]
                    adj = 1 if sk.parents[j] == a and k == ka + 1 else 0
                    score = tuple(x + y for x, y in zip(prev, (own[0], adj) + own[2:]))
                    if score > choice[0]:
                        choice = (score, (a, ka))
            best[(j, k)] = choice
    if not best:
        return {}
    end = max(best, key=lambda key: (best[key][0], -key[0]))
    out: dict[int, str] = {}
    node: tuple[int, int] | None = end
    while node is not None:
        out[node[0]] = roles[node[1]]
        node = best[node][1]
    return out


def _label(sk: _Skeleton) -> None:
    """Fill ``sk.labels`` (limb joints, pelvis, head), ``sk.spine`` and ``sk.neck``."""
    _assign_sides(sk)
    limb_start: dict[tuple[str, str], int] = {}
    for side in ("L", "R"):
        for limb, roles in (("leg", LEG), ("arm", ARM)):
            chain = _best_chain(sk, side, roles)
            for j, role in chain.items():
                pref = sk.parsed[j].roles.index(role)
                how = "name" if pref == 0 and sk.side_how[j] == "name" else "hierarchy"
                sk.labels[j] = (role, side, how)
            if chain:
                limb_start[(side, limb)] = min(chain, key=lambda j: sk.depth[j])
        # Thumb: the shallowest (then lowest-numbered) thumb joint under the hand, else anywhere on that side.
        hand = [j for j, lab in sk.labels.items() if lab[:2] in (("hand", side), ("finger_base", side))]
        thumbs = [j for j, p in enumerate(sk.parsed) if sk.sides[j] == side and p.roles[:1] == ("thumb",)]
        under = [j for j in thumbs if any(sk.is_descendant(j, h) for h in hand)]
        if under or thumbs:
            j = min(under or thumbs, key=lambda j: (sk.depth[j], sk.parsed[j].rank, j))
            sk.labels[j] = ("thumb", side, "name" if sk.side_how[j] == "name" else "hierarchy")

    # Pelvis: named (a "root" only when nothing else is), else the legs' common ancestor, else 3 children.
    named = [j for j, p in enumerate(sk.parsed) if p.roles[:1] == _P]
    if named:
        sk.pelvis = min(named, key=lambda j: (sk.parsed[j].word == "root", sk.depth[j], j))
        sk.pelvis_how = "name"
    else:
        legs = [j for (side, limb), j in limb_start.items() if limb == "leg"]
        if len(legs) == 2:
            common = [a for a in sk.ancestors(legs[0]) if a in sk.ancestors(legs[1])]
            sk.pelvis = common[0] if common else None
        if sk.pelvis is None:
            sk.pelvis = next((j for j in range(len(sk.names)) if len(sk.children[j]) >= 3), None)
        sk.pelvis_how = "hierarchy"
    if sk.pelvis is None:
        return
    sk.labels[sk.pelvis] = ("pelvis", "", sk.pelvis_how)

    # Head and the spine chain between the pelvis and it.
    heads = [j for j, p in enumerate(sk.parsed) if p.roles[:1] == _H and sk.is_descendant(j, sk.pelvis)]
    head = min(heads, key=lambda j: (sk.depth[j], j)) if heads else None
    arms = [j for (side, limb), j in limb_start.items() if limb == "arm"]
    if head is not None:
        sk.labels[head] = ("head", "", "name")
        end = head
    else:
        named_spine = [j for j, p in enumerate(sk.parsed) if p.roles[:1] in (_S, _N) and sk.is_descendant(j, sk.pelvis)]
        common = None
        if arms:
            anc = [set(sk.ancestors(a)) for a in arms]
            common = max((a for a in sk.ancestors(arms[0]) if all(a in s for s in anc)), key=lambda a: sk.depth[a],
                         default=None)
        end = max(named_spine, key=lambda j: (sk.depth[j], -j)) if named_spine else common
        if end is None or not sk.is_descendant(end, sk.pelvis):
            return
    path = [j for j in reversed(sk.ancestors(end)) if sk.depth[j] > sk.depth[sk.pelvis]]
    if head is None:
        path.append(end)
    path = [j for j in path if not sk.parsed[j].ignored and j not in sk.labels]
    split = next((i for i, j in enumerate(path) if sk.parsed[j].roles[:1] == _N), None)
    if split is None:
        branch = [i for i, j in enumerate(path) if any(sk.is_descendant(a, j) for a in arms)]
        split = branch[-1] + 1 if branch else len(path)
    sk.spine, sk.neck = path[:split], path[split:]


def _spread(src: list[int], dst: list[int]) -> list[tuple[int, int]]:
    """Pairs of two chains by relative position (first to first, last to last); the longer chain's
    extra joints are left out."""
    ns, nd = len(src), len(dst)
    if ns == 0 or nd == 0:
        return []
    if ns >= nd:
        return [(src[int(np.floor(k * (ns - 1) / (nd - 1) + 0.5)) if nd > 1 else 0], dst[k]) for k in range(nd)]
    return [(src[i], dst[int(np.floor(i * (nd - 1) / (ns - 1) + 0.5)) if ns > 1 else 0]) for i in range(ns)]


# ------------------------------------------------------------------------------------------------
# Matching
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JointMatch:
    """An automatic BVH -> rig joint map (``match_joints``).

    Attributes:
        joint_map: ``{bvh_joint: rig_joint}``, in rig joint order.
        unmatched_source: BVH joints not in the map, in file order.
        unmatched_rig: Rig joints no BVH joint maps to, in rig order (they follow their parent).
        how: Per mapped BVH joint, ``"name"`` (its name says its role and side) or ``"hierarchy"``
            (an ambiguous name or a missing side decided by the chain, the geometry, or a spine chain
            of another length).
        naming: The naming the clip's names fit best: a key of ``NAMINGS`` or ``"generic"``.
        roles: Per mapped rig joint, its role (and side), e.g. ``"L upper_leg"``, for messages.
        important_unmatched: Rig joints in ``unmatched_rig`` that matter (see ``IMPORTANT``).
        guesses: ``{bvh_joint: rig_joint}`` for unmatched joints, from the hierarchy and the rest
            directions only (used in ``suggestion``, never applied).
        source: The clip's source, for messages.
    """

    joint_map: dict[str, str]
    unmatched_source: list[str]
    unmatched_rig: list[str]
    how: dict[str, str]
    naming: str
    roles: dict[str, str] = field(default_factory=dict)
    important_unmatched: list[str] = field(default_factory=list)
    guesses: dict[str, str] = field(default_factory=dict)
    source: str = ""

    def suggestion(self, rig_joints: list[str] | None = None) -> str:
        """A ``motion.joint_map`` YAML snippet: the found pairs, the guesses (marked), and a commented
        placeholder line for each other joint of ``rig_joints`` (default: ``important_unmatched``)."""
        q = json.dumps
        lines = ["motion:", "  joint_map:"]
        lines += [f"    {q(k)}: {q(v)}" for k, v in self.joint_map.items()]
        lines += [f"    {q(k)}: {q(v)}  # guessed from the hierarchy: check" for k, v in self.guesses.items()]
        guessed = set(self.guesses.values())
        todo = [r for r in (self.important_unmatched if rig_joints is None else rig_joints) if r not in guessed]
        lines += [f"    # \"<BVH joint>\": {q(r)}" for r in todo]
        return "\n".join(lines)


def _bvh_rest_positions(clip: BvhClip) -> np.ndarray:
    """Joint positions of the zero-rotation pose (OFFSETs chained) [file units], (J, 3) float64."""
    pos = np.zeros((clip.num_joints, 3))
    for j, p in enumerate(clip.parents):
        pos[j] = clip.offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos


def _yaw_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation about +y taking horizontal direction ``a`` to ``b``, (3, 3)."""
    ang = np.arctan2(b[0], b[2]) - np.arctan2(a[0], a[2])
    c, s = np.cos(ang), np.sin(ang)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _guess(src: _Skeleton, dst: _Skeleton, pairs: dict[int, int]) -> dict[int, int]:
    """Guesses for unmatched rig joints, top-down: among the unmatched children of the BVH partner of
    a rig joint's parent, the one whose rest subtree points most the same way (cosine > 0.5).
    Zero-length bones (a joint at its parent's position, like CMU's ``LHipJoint``) are passed over
    on both sides: their children stand in for them."""
    rot = _yaw_between(src.lateral, dst.lateral)
    spos, scen = src.pos @ rot.T, src.centroid @ rot.T
    taken = set(pairs)
    inv = {r: s for s, r in pairs.items()}
    out: dict[int, int] = {}

    def kids(sk: _Skeleton, pos: np.ndarray, j: int, keep) -> list[int]:
        scale = max(float(np.ptp(pos, axis=0).max()), 1e-12)
        found, stack = [], list(sk.children[j])
        while stack:
            c = stack.pop(0)
            if not keep(c) and sk.children[c] and np.linalg.norm(pos[c] - pos[sk.parents[c]]) < 1e-4 * scale:
                stack += sk.children[c]
            else:
                found.append(c)
        return found

    def unit(v: np.ndarray) -> np.ndarray | None:
        n = np.linalg.norm(v)
        return v / n if n > 1e-9 else None

    def is_leaf(sk: _Skeleton, j: int) -> bool:
        return all(sk.parsed[c].ignored for c in sk.children[j])

    def leaf_end(c: int) -> int:
        """End of the unmatched single-child rig chain from ``c`` if it ends in a leaf (Neck1 -> Head), else ``c``."""
        end = c
        while len(dst.children[end]) == 1 and dst.children[end][0] not in inv:
            end = dst.children[end][0]
        return end if not dst.children[end] else c

    def visit(r: int) -> None:
        rig_kids = kids(dst, dst.pos, r, lambda c: c in inv)
        s = inv.get(r)
        if s is not None:
            free = [b for b in kids(src, spos, s, lambda b: b in taken) if b not in taken and not src.parsed[b].ignored]
            scores = []
            for c in rig_kids:
                d_rig = unit(dst.centroid[c] - dst.pos[r])
                for b in free:
                    d_src = unit(scen[b] - spos[s])
                    if c not in inv and d_rig is not None and d_src is not None:
                        scores.append((float(d_rig @ d_src), c, b))
            for cos, c, b in sorted(scores, reverse=True):
                if cos > 0.5 and c not in inv and b not in taken:
                    target = leaf_end(c) if is_leaf(src, b) else c  # a BVH chain ending early ends at the rig's leaf
                    inv[target], out[b] = b, target
                    taken.add(b)
        for c in rig_kids:
            visit(c)

    for r in range(len(dst.names)):
        if dst.parents[r] < 0:
            visit(r)
    return dict(sorted(out.items(), key=lambda item: item[1]))


def match_joints(clip: BvhClip, rig: Rig) -> JointMatch:
    """Map the clip's joints onto the rig's by names and hierarchy (method in the module docstring).

    Args:
        clip: The BVH clip (any units; only names, parents and OFFSETs are used).
        rig: The target skeleton (its names, parents and rest heads).

    Returns:
        The map and what could not be matched. Never raises for an unknown naming: check
        ``joint_map`` for the rig root and ``important_unmatched`` (``retarget_bvh`` does).
    """
    src = _Skeleton(list(clip.joint_names), clip.parents.astype(np.int64), _bvh_rest_positions(clip))
    dst = _Skeleton(list(rig.joint_names), rig.parents.astype(np.int64), rig.heads.astype(np.float64))
    _label(src)
    _label(dst)
    pairs: dict[int, int] = {}  # bvh joint -> rig joint
    how: dict[int, str] = {}
    by_label = {(role, side): j for j, (role, side, _) in dst.labels.items()}
    for j, (role, side, h) in src.labels.items():
        r = by_label.get((role, side))
        if r is not None:
            pairs[j] = r
            how[j] = h
    for s_chain, d_chain in ((src.spine, dst.spine), (src.neck, dst.neck)):
        same = len(s_chain) == len(d_chain)
        for s, r in _spread(s_chain, d_chain):
            pairs[s] = r
            role = "neck" if s_chain is src.neck else "spine"
            how[s] = "name" if same and src.parsed[s].roles[:1] == (role,) else "hierarchy"
    order = sorted(pairs, key=lambda s: pairs[s])
    joint_map = {clip.joint_names[s]: rig.joint_names[pairs[s]] for s in order}
    rig_roles = {r: f"{side} {role}".strip() for r, (role, side, _) in dst.labels.items()}
    rig_roles.update({r: "spine" for r in dst.spine})
    rig_roles.update({r: "neck" for r in dst.neck})
    mapped = set(pairs.values())
    unmatched_rig = [n for r, n in enumerate(rig.joint_names) if r not in mapped]
    spine_mapped = bool(mapped & set(dst.spine))  # extra spine joints follow their parents: not reported
    important = [rig.joint_names[r] for r in range(len(rig)) if r not in mapped
                 and rig_roles.get(r, "").split(" ")[-1] in IMPORTANT and not (r in dst.spine and spine_mapped)]
    root = int(np.flatnonzero(rig.parents < 0)[0])
    if root not in mapped and rig.joint_names[root] not in important:
        important.insert(0, rig.joint_names[root])
    guesses = _guess(src, dst, pairs)
    return JointMatch(
        joint_map=joint_map,
        unmatched_source=[n for j, n in enumerate(clip.joint_names) if j not in pairs],
        unmatched_rig=unmatched_rig,
        how={clip.joint_names[s]: how[s] for s in order},
        naming=_detect_naming(list(clip.joint_names)),
        roles={rig.joint_names[r]: rig_roles.get(r, "") for r in sorted(mapped)},
        important_unmatched=important,
        guesses={clip.joint_names[b]: rig.joint_names[c] for b, c in guesses.items()},
        source=clip.source,
    )
