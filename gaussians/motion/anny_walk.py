"""The walk cycle shipped with Anny (``anny/data/mpfb2/walkcycles/``), as a ``Motion`` on the ``cmu_mb`` rig.

What the file is: an MPFB2 (MakeHuman for Blender) export of Blender F-curves, authored on the
``default_no_toes`` rig with MPFB2's IK helpers. Per bone and Blender frame it has keyframes of
``location`` / ``rotation_euler`` (XYZ, radians) / ``scale`` with Bezier handles. Only a few
deform bones are keyed directly (``root``, ``spine05..01``, ``neck01``, ``head``, the clavicles,
the big toes); legs and arms are driven by helper bones that are *not* in any shipped rig:
``*_foot_ik`` / ``*_hand_ik`` (IK targets; their rest frame is the foot / wrist bone's) and
``*_knee_ik`` / ``*_elbow_ik`` (in front of the knees / behind the elbows: used here as pole
targets). The cycle is 40 frames, the root walks 0.785 m along +forward per cycle, the feet are
world-space, the hand and elbow targets move with the root.

How it is mapped (the file cannot be played as plain forward kinematics on any rig, so this is a
reconstruction, not Blender's evaluation):

* F-curves are evaluated as Blender does for Bezier keys (handles in (frame, value), segment
  handles scaled down when they overlap). Each curve is made periodic over the 40-frame cycle
  (curves whose last key is earlier are closed with their first key); location curves carry
  their per-cycle drift from cycle to cycle (``value(f + 40 c) = value(f) + c (value(40) -
  value(0))``).
* Bone rest frames are Blender's (y along the bone, roll from the rig file), computed from
  ``rigs/standard/rig.default_no_toes.json`` heads / tails / rolls; pose-bone transforms are
  ``rest @ T(location) @ R(euler)``, turned into world rotations / displacements and into our
  y-up world with ``ANNY_TO_WORLD``.
* On the ``cmu_mb`` rig: ``Hips`` gets the ``root`` motion; ``LowerBack``, ``Spine``,
  ``Spine1``, ``Neck`` / ``Neck1``, ``Head``, ``*Shoulder``, ``*ToeBase`` get the global
  rotations of ``spine04``, ``spine03``, ``spine01``, ``neck03``, ``head``, the clavicles and
  ``toe1-1``; each leg and arm is solved by analytic two-bone IK (hip -> knee -> ankle, shoulder
  -> elbow -> wrist, the rig's own bone lengths) to the ankle / wrist target with the knee /
  elbow target as pole; the feet and hands copy their target's rotation (as MPFB2's
  "target rotates foot/hand" option does). Fingers follow the hands, ``*HipJoint`` the hips.
* Lengths are scaled by the avatar's leg (arm) length over the file's ``leg_length``
  (``arm_length``); planted feet are then put at their rest height (``ground="contact"``, the
  same rule as ``retarget.retarget_bvh``).

Only the ``cmu_mb`` rig (CMU joint names) is supported; the default 104-bone Anny rig is not
(the same targets could drive it, but nothing here builds that rig). Blender frames are played
at ``frame_rate`` (24 fps, Blender's default; the file does not store it) times ``speed``.
"""

from __future__ import annotations

import functools
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaussians.core.geometry import orthonormalize
from gaussians.core.types import Rig
from gaussians.motion.base import forward_kinematics
from gaussians.motion.bvh import euler_matrices
from gaussians.motion.retarget import END_MODES, SampledMotion, _contact_lift

__all__ = ["WalkCycle", "FCurve", "load_walk_cycle", "walk_cycle_path", "anny_walk_motion", "blender_bone_matrix"]

logger = logging.getLogger(__name__)

WALK_CYCLE_FILE = "crappy_experimental_female.json"
_RIG_FILE = "rig.default_no_toes.json"
#: Anny (z up, facing -y) -> our world (y up, facing +z); same as ``anny_avatar.ANNY_TO_WORLD``.
_A = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_CMU_REQUIRED = [
    "Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint", "RightUpLeg",
    "RightLeg", "RightFoot", "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand",
]  # fmt: skip


def _anny_data_dir() -> Path:
    import importlib.util

    spec = importlib.util.find_spec("anny")
    if spec is None or spec.origin is None:
        raise ValueError("the anny package must be installed to read its walk cycle, got no 'anny' module")
    return Path(spec.origin).parent / "data" / "mpfb2"


def walk_cycle_path() -> Path:
    """The walk-cycle JSON shipped in the ``anny`` package."""
    return _anny_data_dir() / "walkcycles" / WALK_CYCLE_FILE


# ------------------------------------------------------------------------------------------------
# F-curves
# ------------------------------------------------------------------------------------------------


@dataclass
class FCurve:
    """One Blender F-curve with Bezier keyframes.

    Attributes:
        frames: Key frames (Blender frame numbers), shape (K,), float64, increasing.
        values: Key values, shape (K,), float64.
        left: Left handles (frame, value), shape (K, 2), float64.
        right: Right handles (frame, value), shape (K, 2), float64.
        interpolation: Per key, ``"BEZIER"``, ``"LINEAR"`` or ``"CONSTANT"`` (for the segment after it).
    """

    frames: np.ndarray
    values: np.ndarray
    left: np.ndarray
    right: np.ndarray
    interpolation: list[str]

    def __call__(self, f: np.ndarray) -> np.ndarray:
        """Values at frames ``f`` (any shape), float64; constant outside the keyed range."""
        f = np.asarray(f, dtype=np.float64)
        k = len(self.frames)
        if k == 1:
            return np.full(f.shape, self.values[0])
        fc = np.clip(f, self.frames[0], self.frames[-1])
        i = np.clip(np.searchsorted(self.frames, fc, side="right") - 1, 0, k - 2)
        x0, x3 = self.frames[i], self.frames[i + 1]
        y0, y3 = self.values[i], self.values[i + 1]
        # Blender's BKE_fcurve_correct_bezpart: shrink handles that overlap in x.
        h1 = self.right[i] - np.stack([x0, y0], -1)
        h2 = self.left[i + 1] - np.stack([x3, y3], -1)
        length = x3 - x0
        l1, l2 = np.abs(h1[..., 0]), np.abs(h2[..., 0])
        tot = l1 + l2
        fac = np.where(tot > length, length / np.maximum(tot, 1e-300), 1.0)[..., None]
        h1, h2 = h1 * fac, h2 * fac
        x1, y1 = x0 + h1[..., 0], y0 + h1[..., 1]
        x2, y2 = x3 + h2[..., 0], y3 + h2[..., 1]
        lo, hi = np.zeros_like(fc), np.ones_like(fc)
        for _ in range(52):  # bisection on the (monotonic) x(t)
            t = 0.5 * (lo + hi)
            x = ((1 - t) ** 3) * x0 + 3 * ((1 - t) ** 2) * t * x1 + 3 * (1 - t) * t * t * x2 + t**3 * x3
            lo = np.where(x < fc, t, lo)
            hi = np.where(x < fc, hi, t)
        t = 0.5 * (lo + hi)
        bez = ((1 - t) ** 3) * y0 + 3 * ((1 - t) ** 2) * t * y1 + 3 * (1 - t) * t * t * y2 + t**3 * y3
        u = (fc - x0) / np.maximum(length, 1e-300)
        interp = np.asarray(self.interpolation)[i]
        out = np.where(interp == "LINEAR", y0 + u * (y3 - y0), bez)
        out = np.where(interp == "CONSTANT", y0, out)
        out = np.where(fc >= self.frames[-1], self.values[-1], out)
        return np.where(fc <= self.frames[0], self.values[0], out)

    def closed(self, period: float) -> "FCurve":
        """This curve with a key at ``frames[0] + period`` equal to the first key when missing."""
        end = self.frames[0] + period
        if len(self.frames) < 2 or self.frames[-1] >= end - 1e-9:
            return self
        shift = np.array([period, 0.0])
        return FCurve(
            np.append(self.frames, end), np.append(self.values, self.values[0]),
            np.vstack([self.left, self.left[:1] + shift]), np.vstack([self.right, self.right[:1] + shift]),
            self.interpolation + [self.interpolation[0]],
        )  # fmt: skip


@dataclass
class WalkCycle:
    """The parsed walk cycle.

    Attributes:
        curves: ``{bone: {property: [FCurve per component]}}`` (``location``, ``rotation_euler``, ``scale``).
        period_frames: Cycle length [Blender frames] (last key frame of the file).
        leg_length: Leg length [m] of the body it was authored on (file metadata).
        arm_length: Arm length [m] of that body.
        rig: Name of the rig it was authored on (``default_no_toes``).
        source: The file.
    """

    curves: dict[str, dict[str, list[FCurve]]]
    period_frames: float
    leg_length: float
    arm_length: float
    rig: str
    source: str

    def value(self, bone: str, prop: str, f: np.ndarray) -> np.ndarray:
        """Periodic value of ``bone.prop`` at frames ``f`` (any real frames), shape f.shape + (3,).

        Location curves carry their per-cycle drift; unkeyed properties are 0 (1 for scale).
        """
        f = np.asarray(f, dtype=np.float64)
        comps = self.curves.get(bone, {}).get(prop)
        if comps is None:
            return np.full(f.shape + (3,), 1.0 if prop == "scale" else 0.0)
        p = self.period_frames
        c = np.floor(f / p + 1e-12)
        local = f - c * p
        out = []
        for curve in comps:
            v = curve(local)
            if prop == "location":
                v = v + c * (curve(np.array(p)) - curve(np.array(0.0)))
            out.append(v)
        return np.stack(out, axis=-1)


def load_walk_cycle(path: str | Path | None = None) -> WalkCycle:
    """Read an MPFB2 walk-cycle JSON (default: the one shipped with ``anny``).

    Raises:
        ValueError: naming the file and the key when the layout is not the expected one.
    """
    path = Path(path) if path is not None else walk_cycle_path()
    with open(path, "r", encoding="utf-8") as f:
        data = json.load(f)
    for key in ("animation_data", "metadata"):
        if key not in data:
            raise ValueError(f"{path}: key {key!r} must be present, got keys {sorted(data)}")
    meta = data["metadata"]
    curves: dict[str, dict[str, list[FCurve]]] = {}
    last = 0.0
    for bone, frames in data["animation_data"].items():
        per_prop: dict[str, list[list]] = {}
        for frame_str, props in sorted(frames.items(), key=lambda kv: float(kv[0])):
            for prop, entry in props.items():
                values, metas = entry.get("values"), entry.get("metadata")
                if not isinstance(values, list) or not isinstance(metas, list) or len(values) != len(metas):
                    raise ValueError(f"{path}: {bone}/{frame_str}/{prop} must have matching 'values' and 'metadata' lists")
                rows = per_prop.setdefault(prop, [[] for _ in values])
                for comp, (v, m) in enumerate(zip(values, metas)):
                    if m:  # an empty metadata dict = no key on this component
                        rows[comp].append((float(frame_str), float(v), m))
        curves[bone] = {}
        for prop, rows in per_prop.items():
            comps = []
            for keys in rows:
                if not keys:
                    rest_value = np.array([1.0 if prop == "scale" else 0.0])
                    comps.append(FCurve(np.zeros(1), rest_value, np.zeros((1, 2)), np.zeros((1, 2)), ["BEZIER"]))
                    continue
                last = max(last, keys[-1][0])
                comps.append(FCurve(
                    np.array([k[0] for k in keys]), np.array([k[1] for k in keys]),
                    np.array([k[2].get("handle_left", [k[0], k[1]]) for k in keys], dtype=np.float64),
                    np.array([k[2].get("handle_right", [k[0], k[1]]) for k in keys], dtype=np.float64),
                    [str(k[2].get("interpolation", "BEZIER")) for k in keys],
                ))  # fmt: skip
            curves[bone][prop] = comps
    if not last > 0:
        raise ValueError(f"{path}: the keyframes must span more than one frame, got a last key at {last}")
    for bone in curves:
        for prop in curves[bone]:
            curves[bone][prop] = [c.closed(last) if len(c.frames) > 1 else c for c in curves[bone][prop]]
    return WalkCycle(
        curves, last, float(meta.get("leg_length", 0.0)), float(meta.get("arm_length", 0.0)), str(meta.get("rig", "")), str(path)
    )


# ------------------------------------------------------------------------------------------------
# Blender bone frames and the authoring rig
# ------------------------------------------------------------------------------------------------


def blender_bone_matrix(head: np.ndarray, tail: np.ndarray, roll: float) -> np.ndarray:
    """Blender's rest rotation of a bone (``vec_roll_to_mat3``): y along head -> tail, then roll.

    Returns:
        Rotation, shape (3, 3), float64, columns = the bone's local x, y, z axes.
    """
    nor = np.asarray(tail, np.float64) - np.asarray(head, np.float64)
    n = np.linalg.norm(nor)
    if not n > 0:
        raise ValueError(f"bone head and tail must differ, got {head} and {tail}")
    x, y, z = nor / n
    theta, theta_alt = 1.0 + y, x * x + z * z
    safe, critical = 6.1e-3, 2.5e-4
    b = np.eye(3)
    if theta > safe or theta_alt > critical * critical:
        if theta <= safe:
            theta = theta_alt * 0.5 + theta_alt * theta_alt * 0.125
        b[1, 0], b[0, 1], b[1, 1], b[2, 1], b[1, 2] = -x, x, y, z, -z
        b[0, 0] = 1 - x * x / theta
        b[2, 2] = 1 - z * z / theta
        b[0, 2] = b[2, 0] = -x * z / theta
    else:
        b[0, 0] = b[1, 1] = -1.0
    axis = np.array([x, y, z])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    roll_m = np.eye(3) + math.sin(roll) * k + (1 - math.cos(roll)) * (k @ k)
    return orthonormalize(roll_m @ b)


@functools.lru_cache(maxsize=1)
def _authoring_rig() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``{bone: (head, tail, rest rotation)}`` of the authoring rig (Anny coordinates), plus the IK helpers."""
    path = _anny_data_dir() / "rigs" / "standard" / _RIG_FILE
    with open(path, "r", encoding="utf-8") as f:
        data = json.load(f)
    out = {}
    for name, bone in data.items():
        h = np.asarray(bone["head"]["default_position"], np.float64)
        t = np.asarray(bone["tail"]["default_position"], np.float64)
        out[name] = (h, t, blender_bone_matrix(h, t, float(bone.get("roll", 0.0))))
    for side in ("L", "R"):
        name = "left" if side == "L" else "right"
        out[f"{name}_foot_ik"] = out[f"foot.{side}"]
        out[f"{name}_hand_ik"] = out[f"wrist.{side}"]
        for helper, bone, frac in (("knee_ik", f"upperleg02.{side}", 0.2), ("elbow_ik", f"upperarm02.{side}", 1 / 3)):
            h, t, _ = out[bone]  # MPFB2: head at the bone's tail, pointing on along the bone, roll 0
            out[f"{name}_{helper}"] = (t, t + (t - h) * frac, blender_bone_matrix(t, t + (t - h) * frac, 0.0))
    return out


# ------------------------------------------------------------------------------------------------
# Two-bone IK
# ------------------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def _perp(v: np.ndarray, axis: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Unit component of ``v`` perpendicular to unit ``axis`` (``fallback`` where it vanishes)."""
    p = v - np.sum(v * axis, -1, keepdims=True) * axis
    n = np.linalg.norm(p, axis=-1, keepdims=True)
    fb = fallback - np.sum(fallback * axis, -1, keepdims=True) * axis
    return np.where(n > 1e-9, p / np.maximum(n, 1e-12), _unit(fb))


def _frame(direction: np.ndarray, hinge: np.ndarray) -> np.ndarray:
    """Orthonormal frames [d, h, d x h] (columns) from a direction and a roughly perpendicular hinge."""
    d = _unit(direction)
    h = _perp(hinge, d, np.broadcast_to([1.0, 0.0, 0.0], d.shape))
    return np.stack([d, h, np.cross(d, h)], axis=-1)


def _two_bone_ik(root, target, pole, rest_root, rest_mid, rest_end, rest_pole_dir):
    """Global rotations of the two segments of a chain reaching ``target`` with the middle joint on
    the side of ``pole`` (all (T, 3) world positions except the (3,) rest ones).

    Returns:
        ``(q_upper, q_lower, miss)``: rotations (T, 3, 3) taking the rest segments to the posed
        ones (hinge axes matched), and the distance the end misses the target by [m], (T,).
    """
    l1 = np.linalg.norm(rest_mid - rest_root)
    l2 = np.linalg.norm(rest_end - rest_mid)
    v = target - root
    dist = np.linalg.norm(v, axis=-1)
    w = _unit(v)
    reach = np.clip(dist, abs(l1 - l2) + 1e-6, (l1 + l2) * (1 - 1e-6))
    side = _perp(pole - root, w, np.broadcast_to(rest_pole_dir, w.shape))
    cos_a = np.clip((l1 * l1 + reach * reach - l2 * l2) / (2 * l1 * reach), -1.0, 1.0)
    mid = root + l1 * (cos_a[:, None] * w + np.sqrt(1 - cos_a**2)[:, None] * side)
    end = root + reach[:, None] * w
    hinge = np.cross(w, side)
    w0 = _unit(rest_end - rest_root)
    side0 = _perp(rest_pole_dir, w0, np.array([0.0, 0.0, 1.0]))
    hinge0 = np.cross(w0, side0)
    q1 = _frame(mid - root, hinge) @ np.swapaxes(_frame(rest_mid - rest_root, hinge0), -1, -2)
    q2 = _frame(end - mid, hinge) @ np.swapaxes(_frame(rest_end - rest_mid, hinge0), -1, -2)
    return q1, q2, np.abs(dist - reach)


# ------------------------------------------------------------------------------------------------
# The motion
# ------------------------------------------------------------------------------------------------


def _world_rot(b: np.ndarray, euler_xyz: np.ndarray) -> np.ndarray:
    """World (our axes) rotation of a pose-bone rotation: ``A B R B^T A^T``, (T, 3, 3)."""
    r = euler_matrices(np.rad2deg(euler_xyz[..., ::-1]), "ZYX")  # Blender XYZ: R = Rz Ry Rx
    m = _A @ b
    return m @ r @ m.T


def anny_walk_motion(
    rig: Rig,
    speed: float = 1.0,
    cycles: int = 2,
    end: str = "loop",
    fps: float = 30.0,
    frame_rate: float = 24.0,
    ground: str = "contact",
    path: str | Path | None = None,
) -> SampledMotion:
    """Anny's shipped walk cycle on a ``cmu_mb`` rig, walking along +z (see the module docstring).

    Args:
        rig: An Anny ``cmu_mb`` rig (CMU joint names; e.g. ``build_anny_avatar().rig``).
        speed: Playback speed factor (> 0): 1 plays the Blender frames at ``frame_rate``.
        cycles: Number of walk cycles (two steps each) sampled, >= 1.
        end: ``"loop"`` (default: the walk goes on, the whole pose carried forward by the sampled
            cycles' displacement each repeat), ``"hold"`` or ``"stop"`` (see ``SampledMotion``).
        fps: Sample rate of the returned motion [1/s].
        frame_rate: Blender frames per second of the cycle at ``speed = 1`` (the file does not say).
        ground: ``"contact"`` (planted feet at their rest height) or ``"none"``.
        path: Another MPFB2 walk-cycle JSON authored on the same rig; None = the shipped one.

    Returns:
        A ``SampledMotion`` from t = 0 to ``cycles * 40 / (frame_rate * speed)`` seconds.
    """
    missing = [n for n in _CMU_REQUIRED if n not in rig.joint_names]
    if missing:
        raise ValueError(f"rig must be an Anny cmu_mb rig with CMU joint names; missing joints {missing}")
    for name, value in (("speed", speed), ("fps", fps), ("frame_rate", frame_rate)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value}")
    if not (isinstance(cycles, (int, np.integer)) and cycles >= 1):
        raise ValueError(f"cycles must be an integer >= 1, got {cycles!r}")
    if end not in END_MODES:
        raise ValueError(f"end must be one of {list(END_MODES)}, got {end!r}")
    if ground not in ("contact", "none"):
        raise ValueError(f"ground must be 'contact' or 'none', got {ground!r}")
    walk = load_walk_cycle(path)
    src = _authoring_rig()
    p = walk.period_frames
    duration = cycles * p / (frame_rate * speed)
    n = int(math.ceil(duration * fps - 1e-6)) + 1  # the last sample ends the last cycle exactly
    times = np.linspace(0.0, duration, n)
    frames = np.minimum(times * frame_rate * speed, cycles * p)
    t_count = len(frames)

    idx = {name: i for i, name in enumerate(rig.joint_names)}
    heads = rig.heads.astype(np.float64)
    hd = lambda name: heads[idx[name]]  # noqa: E731
    leg = np.linalg.norm(hd("LeftUpLeg") - hd("LeftFoot"))
    arm = np.linalg.norm(hd("LeftArm") - hd("LeftHand"))
    s_leg = leg / walk.leg_length if walk.leg_length > 0 else 1.0
    s_arm = arm / walk.arm_length if walk.arm_length > 0 else 1.0

    def loc(bone):
        return walk.value(bone, "location", frames)

    def cycle_drift(bone, scale):
        b = src[bone][2]
        ends = (walk.value(bone, "location", np.array([0.0, p])) @ b.T) @ _A.T * scale
        return ends[1] - ends[0]

    root_drift = cycle_drift("root", s_leg)
    root_drift[1] = 0.0

    def world_disp(bone, scale):
        """World displacement (T, 3) of a world-space bone; its drift per cycle is replaced by the
        root's, levelled (the file's drifts are along rest axes that are not exactly level and
        differ by a few cm between bones: the walk would climb and not loop)."""
        b = src[bone][2]
        d = (loc(bone) @ b.T) @ _A.T * scale
        return d - (frames / p)[:, None] * (cycle_drift(bone, scale) - root_drift)[None, :]

    def closed_disp(bone, scale):
        """World displacement (T, 3), in rest axes, of a root-parented bone, drift-free per cycle."""
        b = src[bone][2]
        d = (loc(bone) @ b.T) @ _A.T * scale
        return d - (frames / p)[:, None] * cycle_drift(bone, scale)[None, :]

    def rot(bone):
        return _world_rot(src[bone][2], walk.value(bone, "rotation_euler", frames))

    # Root: rotation about its head, displacement along its rest axes.
    q_root = rot("root")
    disp_root = world_disp("root", s_leg)
    pivot = hd("Hips") + _A @ (src["root"][0] - src["spine05"][0])  # root head (the cmu Hips head is spine05's)

    def root_motion(x):  # rest world points (T, 3) -> moved with the root
        return pivot + disp_root + np.einsum("tab,tb->ta", q_root, x - pivot)

    q = np.tile(np.eye(3), (t_count, len(rig), 1, 1))
    q[:, idx["Hips"]] = q_root
    chain = q_root
    glob = {}
    for bone in ("spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "neck02", "neck03", "head"):
        chain = chain @ rot(bone)
        glob[bone] = chain
    torso = {"LowerBack": "spine04", "Spine": "spine03", "Spine1": "spine01", "Neck": "neck01", "Neck1": "neck03", "Head": "head"}
    for cmu, bone in torso.items():
        q[:, idx[cmu]] = glob[bone]
    for side, s in (("Left", "L"), ("Right", "R")):
        q[:, idx[f"{side}Shoulder"]] = glob["spine01"] @ rot(f"clavicle.{s}")
    for hip in ("LHipJoint", "RHipJoint"):
        q[:, idx[hip]] = q_root

    # Torso forward kinematics -> where the legs and arms attach.
    def locals_from(qg):
        out = qg.copy()
        for j, par in enumerate(rig.parents):
            if par >= 0:
                out[:, j] = np.swapaxes(qg[:, par], -1, -2) @ qg[:, j]
        return out

    offset = pivot + disp_root - hd("Hips") - np.einsum("tab,b->ta", q_root, pivot - hd("Hips"))
    s_torso = forward_kinematics(rig, locals_from(q), offset).astype(np.float64)

    def posed(name, parent):
        return np.einsum("tab,b->ta", s_torso[:, idx[parent], :3, :3], hd(name)) + s_torso[:, idx[parent], :3, 3]

    misses = []
    forward = np.array([0.0, 0.0, 1.0])
    for side, word in (("Left", "left"), ("Right", "right")):
        hip_j = "LHipJoint" if side == "Left" else "RHipJoint"
        up, knee, ankle = f"{side}UpLeg", f"{side}Leg", f"{side}Foot"
        target = hd(ankle) + world_disp(f"{word}_foot_ik", s_leg)
        pole = hd(knee) + world_disp(f"{word}_knee_ik", s_leg)
        q1, q2, miss = _two_bone_ik(posed(up, hip_j), target, pole, hd(up), hd(knee), hd(ankle), forward)
        q[:, idx[up]], q[:, idx[knee]] = q1, q2
        q_foot = rot(f"{word}_foot_ik")  # the foot copies its IK target's rotation
        q[:, idx[ankle]] = q_foot
        q[:, idx[f"{side}ToeBase"]] = q_foot @ rot(f"toe1-1.{'L' if side == 'Left' else 'R'}")
        misses.append(miss)

        sh, arm_j, fore, hand = f"{side}Shoulder", f"{side}Arm", f"{side}ForeArm", f"{side}Hand"
        target = root_motion(hd(hand) + closed_disp(f"{word}_hand_ik", s_arm))
        pole = root_motion(hd(fore) + closed_disp(f"{word}_elbow_ik", s_arm))
        rest_bend = hd(fore) - hd(arm_j)  # the A-pose elbow is bent: its side of the shoulder-wrist line
        w0 = _unit(hd(hand) - hd(arm_j))
        rest_side = rest_bend - (rest_bend @ w0) * w0
        q1, q2, miss = _two_bone_ik(posed(arm_j, sh), target, pole, hd(arm_j), hd(fore), hd(hand), rest_side)
        q[:, idx[arm_j]], q[:, idx[fore]] = q1, q2
        q[:, idx[hand]] = q_root @ rot(f"{word}_hand_ik")  # root-parented target, copied rotation
        misses.append(miss)
    for j, par in enumerate(rig.parents):  # anything left (fingers, thumbs) follows its parent
        name = rig.joint_names[j]
        if par >= 0 and name not in _CMU_REQUIRED:
            q[:, j] = q[:, par]

    local = locals_from(q)
    s = forward_kinematics(rig, local, offset)
    lift = 0.0
    if ground == "contact":
        feet = [idx[nm] for nm in ("LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase")]
        sf = s[:, feet].astype(np.float64)
        posed_feet = np.einsum("tjab,jb->tja", sf[..., :3, :3], heads[feet]) + sf[..., :3, 3]
        lift = _contact_lift(posed_feet, heads[feet], 1.0 / fps)
        offset = offset + np.array([0.0, lift, 0.0])
        s = forward_kinematics(rig, local, offset)
    cycle_disp = (offset[-1] - offset[0]) if end == "loop" else None
    if cycle_disp is not None:
        cycle_disp[1] = 0.0
    meta = {
        "source": walk.source,
        "authoring_rig": walk.rig,
        "period_frames": p,
        "cycles": int(cycles),
        "cycle_s": p / (frame_rate * speed),
        "scale_leg": float(s_leg),
        "scale_arm": float(s_arm),
        "ik_max_miss_m": float(np.max(misses)),
        "ground_lift_m": float(lift),
        "speed_mps": float(np.linalg.norm((offset[-1] - offset[0])[[0, 2]]) / max(duration, 1e-9)),
    }
    logger.info(
        "Anny walk cycle: %d cycles, %d samples at %g fps, %.2f m/s, IK miss <= %.1f mm",
        cycles, t_count, fps, meta["speed_mps"], 1e3 * meta["ik_max_miss_m"],
    )
    return SampledMotion(rig, times, s, end=end, loop_offset=cycle_disp, meta=meta)
