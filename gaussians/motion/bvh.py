"""BVH motion-capture files: parsing, forward kinematics, unit conversion, resampling (NumPy only).

A BVH file has a ``HIERARCHY`` (``ROOT`` / ``JOINT`` / ``End Site`` blocks with ``OFFSET`` and
``CHANNELS``) and a ``MOTION`` section (``Frames:``, ``Frame Time:``, then one line of channel
values per frame). Conventions used here (those of the format and of the common exporters):

* Angles in the file are degrees. For a joint whose rotation channels appear in the order
  ``c1 c2 c3`` (e.g. ``Zrotation Yrotation Xrotation``) the local rotation is
  ``R = R_c1(a1) @ R_c2(a2) @ R_c3(a3)`` (intrinsic rotations in the listed order), acting on
  column vectors. Joints may have any subset of the six channels in any order.
* A joint's local translation is ``OFFSET + (Xposition, Yposition, Zposition)`` (missing position
  channels count as zero; the root usually has offset 0, so its position channels are its
  position).
* Global frames: ``G_j = G_parent @ R_j``, ``p_j = p_parent + G_parent @ t_j``; the root's parent is
  the file's world frame. The file's axes are kept (BVH is normally y up, like our world).
* Lengths stay in file units until ``scale_clip`` (or a ``scale`` argument elsewhere) converts them
  to metres. CMU conversions use ``CMU_UNIT_M`` metres per unit.

Line ends may be LF, CRLF or CR, even mixed. Malformed files raise ``ValueError`` naming the file,
the line number and what was expected.
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gaussians.core.atomic import atomic_open
from gaussians.core.geometry import matrix_from_quat, quat_from_matrix, quat_slerp

__all__ = [
    "BvhClip",
    "read_bvh",
    "euler_matrices",
    "euler_from_matrices",
    "local_rotations",
    "local_translations",
    "root_translation",
    "bvh_forward_kinematics",
    "global_positions",
    "end_site_positions",
    "skeleton_height",
    "estimate_scale",
    "scale_clip",
    "slice_frames",
    "resample",
    "write_bvh",
    "clip_from_transforms",
    "CMU_UNIT_M",
    "CHANNEL_NAMES",
]

logger = logging.getLogger(__name__)

#: Metres per unit of the CMU ASF/AMC -> BVH conversions (``(1 / 0.45) * 2.54 / 100``).
CMU_UNIT_M = 2.54 / 45.0

#: The six BVH channel names.
CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_AXIS = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class BvhClip:
    """A parsed BVH file.

    Attributes:
        joint_names: Joint names in file order (parents first), length J (End Sites excluded).
        parents: Parent index per joint, -1 for the root, shape (J,), int32.
        offsets: ``OFFSET`` of each joint from its parent [file units], shape (J, 3), float64.
        channels: Channel names per joint, in file order, e.g. ``("Zrotation", "Yrotation",
            "Xrotation")``; a joint may have none.
        end_sites: ``{joint index: End Site OFFSET [file units], shape (3,), float64}``.
        frames: Channel values per frame (positions in file units, angles in degrees),
            shape (T, C), float64, columns in the order of ``channels`` joint after joint.
        frame_time_s: Time between frames [s].
        source: Where the clip came from (a path, or a note after conversions), for messages.
    """

    joint_names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: dict[int, np.ndarray]
    frames: np.ndarray
    frame_time_s: float
    source: str = ""

    def __post_init__(self) -> None:
        j = len(self.joint_names)
        self.parents = np.asarray(self.parents, dtype=np.int32)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        self.frames = np.asarray(self.frames, dtype=np.float64)
        if self.parents.shape != (j,) or self.offsets.shape != (j, 3) or len(self.channels) != j:
            raise ValueError(
                f"parents, offsets and channels must have {j} rows, got {self.parents.shape}, "
                f"{self.offsets.shape} and {len(self.channels)}"
            )
        for i, p in enumerate(self.parents):
            if not -1 <= p < i:
                raise ValueError(f"parents[{i}] must be -1 or a joint before {i}, got {p}")
        for i, chans in enumerate(self.channels):
            bad = [c for c in chans if c not in CHANNEL_NAMES]
            if bad or len(set(chans)) != len(chans):
                raise ValueError(f"channels of {self.joint_names[i]!r} must be distinct names from {CHANNEL_NAMES}, got {chans}")
        c = sum(len(ch) for ch in self.channels)
        if self.frames.ndim != 2 or self.frames.shape[1] != c:
            raise ValueError(f"frames must have shape (T, {c}), got {self.frames.shape}")
        if not (math.isfinite(self.frame_time_s) and self.frame_time_s > 0):
            raise ValueError(f"frame_time_s must be a finite number > 0, got {self.frame_time_s}")

    # -- sizes and lookups -----------------------------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.frames.shape[1])

    @property
    def fps(self) -> float:
        """Frames per second (``1 / frame_time_s``)."""
        return 1.0 / self.frame_time_s

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame [s]: ``(T - 1) * frame_time_s``."""
        return max(self.num_frames - 1, 0) * self.frame_time_s

    @property
    def times(self) -> np.ndarray:
        """Frame times [s] from 0, shape (T,), float64."""
        return np.arange(self.num_frames) * self.frame_time_s

    @property
    def channel_start(self) -> np.ndarray:
        """Column of each joint's first channel in ``frames``, shape (J,), int64."""
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(counts) else counts

    def index(self, name: str) -> int:
        """Index of joint ``name``; ``ValueError`` listing the joints when absent."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ValueError(f"joint must be one of {self.joint_names}, got {name!r}") from None

    def children(self, j: int) -> list[int]:
        """Indices of the joints whose parent is ``j``."""
        return [int(i) for i in np.flatnonzero(self.parents == j)]

    def channel_values(self, j: int, name: str) -> np.ndarray | None:
        """Values of channel ``name`` of joint ``j`` over the frames, shape (T,), or None if absent."""
        if name not in self.channels[j]:
            return None
        return self.frames[:, self.channel_start[j] + self.channels[j].index(name)]


# ------------------------------------------------------------------------------------------------
# Parsing
# ------------------------------------------------------------------------------------------------


class _Lines:
    """Token cursor over the lines of a file, for error messages with line numbers."""

    def __init__(self, path: str, lines: list[str]):
        self.path = path
        self.lines = lines
        self.i = 0  # index of the current line (0-based)

    def error(self, what: str, lineno: int | None = None) -> ValueError:
        n = self.i + 1 if lineno is None else lineno
        n = min(n, len(self.lines)) if self.lines else 1
        return ValueError(f"{self.path}:{n}: {what}")

    def next_tokens(self, expected: str) -> list[str]:
        """Tokens of the next non-blank line (the cursor moves past it)."""
        while self.i < len(self.lines):
            tokens = self.lines[self.i].split()
            self.i += 1
            if tokens:
                return tokens
        raise ValueError(f"{self.path}:{len(self.lines)}: expected {expected}, got the end of the file")

    @property
    def lineno(self) -> int:
        """Number (1-based) of the line last returned."""
        return self.i


def _floats(cur: _Lines, tokens: list[str], n: int, what: str) -> np.ndarray:
    if len(tokens) != n:
        raise cur.error(f"expected {n} numbers for {what}, got {len(tokens)}: {' '.join(tokens)!r}", cur.lineno)
    try:
        values = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        raise cur.error(f"expected {n} numbers for {what}, got {' '.join(tokens)!r}", cur.lineno) from None
    if not np.all(np.isfinite(values)):
        raise cur.error(f"expected finite numbers for {what}, got {' '.join(tokens)!r}", cur.lineno)
    return values


def _split_brace(tokens: list[str]) -> tuple[list[str], bool]:
    """Tokens without a trailing ``{`` (``JOINT name {`` on one line), and whether it was there."""
    if tokens and tokens[-1] == "{":
        return tokens[:-1], True
    if tokens and tokens[-1].endswith("{") and len(tokens[-1]) > 1:
        return tokens[:-1] + [tokens[-1][:-1]], True
    return tokens, False


def _expect_open(cur: _Lines, had_brace: bool, what: str) -> None:
    if had_brace:
        return
    tokens = cur.next_tokens(f"'{{' after {what}")
    if tokens != ["{"]:
        raise cur.error(f"expected '{{' after {what}, got {' '.join(tokens)!r}", cur.lineno)


def _parse_joint_body(cur: _Lines, name: str, parent: int, out: dict) -> None:
    """Parse ``OFFSET``, ``CHANNELS``, children and the closing brace of joint ``name``."""
    j = len(out["names"])
    out["names"].append(name)
    out["parents"].append(parent)
    tokens = cur.next_tokens(f"OFFSET of joint {name!r}")
    if tokens[0].upper() != "OFFSET":
        raise cur.error(f"expected 'OFFSET x y z' for joint {name!r}, got {' '.join(tokens)!r}", cur.lineno)
    out["offsets"].append(_floats(cur, tokens[1:], 3, f"the OFFSET of joint {name!r}"))
    tokens = cur.next_tokens(f"CHANNELS of joint {name!r}")
    if tokens[0].upper() != "CHANNELS":
        raise cur.error(f"expected 'CHANNELS n name...' for joint {name!r}, got {' '.join(tokens)!r}", cur.lineno)
    try:
        n = int(tokens[1]) if len(tokens) > 1 else -1
    except ValueError:
        n = -1
    if n < 0 or len(tokens) != n + 2:
        raise cur.error(
            f"expected 'CHANNELS n' followed by n channel names for joint {name!r}, got {' '.join(tokens)!r}", cur.lineno
        )
    chans = []
    for c in tokens[2:]:
        canon = {x.lower(): x for x in CHANNEL_NAMES}.get(c.lower())
        if canon is None:
            raise cur.error(f"channel names must be among {list(CHANNEL_NAMES)}, got {c!r} for joint {name!r}", cur.lineno)
        if canon in chans:
            raise cur.error(f"channel {c!r} of joint {name!r} must appear once, got it twice", cur.lineno)
        chans.append(canon)
    out["channels"].append(tuple(chans))
    while True:
        tokens = cur.next_tokens(f"JOINT, End Site or '}}' closing joint {name!r}")
        head, brace = _split_brace(tokens)
        key = head[0].upper() if head else ""
        if tokens == ["}"]:
            return
        if key == "JOINT":
            if len(head) < 2:
                raise cur.error("expected a joint name after JOINT, got none", cur.lineno)
            child = " ".join(head[1:])
            _expect_open(cur, brace, f"JOINT {child}")
            _parse_joint_body(cur, child, j, out)
        elif key == "END":
            if len(head) != 2 or head[1].upper() != "SITE":
                raise cur.error(f"expected 'End Site', got {' '.join(tokens)!r}", cur.lineno)
            _expect_open(cur, brace, "End Site")
            tokens = cur.next_tokens(f"OFFSET of the End Site of {name!r}")
            if tokens[0].upper() != "OFFSET":
                raise cur.error(f"expected 'OFFSET x y z' in the End Site of {name!r}, got {' '.join(tokens)!r}", cur.lineno)
            if j in out["end_sites"]:
                raise cur.error(f"joint {name!r} must have at most one End Site, got a second one", cur.lineno)
            out["end_sites"][j] = _floats(cur, tokens[1:], 3, f"the End Site OFFSET of {name!r}")
            tokens = cur.next_tokens(f"'}}' closing the End Site of {name!r}")
            if tokens != ["}"]:
                raise cur.error(f"expected '}}' closing the End Site of {name!r}, got {' '.join(tokens)!r}", cur.lineno)
        else:
            raise cur.error(f"expected JOINT, End Site or '}}' in joint {name!r}, got {' '.join(tokens)!r}", cur.lineno)


_FRAMES = re.compile(r"^\s*Frames\s*:\s*(\S+)\s*$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S+)\s*$", re.IGNORECASE)


def read_bvh(path: str | os.PathLike) -> BvhClip:
    """Read a BVH file.

    Args:
        path: The ``.bvh`` file (LF, CRLF or CR line ends).

    Returns:
        The clip (offsets in file units, angles in degrees; see ``BvhClip``).

    Raises:
        ValueError: for a malformed file; the message names the file, the line and what was
            expected there.
    """
    path = Path(path)
    with open(path, "r", encoding="utf-8", errors="replace", newline=None) as f:
        lines = f.read().splitlines()
    cur = _Lines(str(path), lines)
    tokens = cur.next_tokens("HIERARCHY")
    if [t.upper() for t in tokens] != ["HIERARCHY"]:
        raise cur.error(f"expected HIERARCHY, got {' '.join(tokens)!r}", cur.lineno)
    out: dict = {"names": [], "parents": [], "offsets": [], "channels": [], "end_sites": {}}
    tokens = cur.next_tokens("ROOT")
    head, brace = _split_brace(tokens)
    if not head or head[0].upper() != "ROOT" or len(head) < 2:
        raise cur.error(f"expected 'ROOT name', got {' '.join(tokens)!r}", cur.lineno)
    root = " ".join(head[1:])
    _expect_open(cur, brace, f"ROOT {root}")
    _parse_joint_body(cur, root, -1, out)
    tokens = cur.next_tokens("MOTION")
    if [t.upper() for t in tokens] != ["MOTION"]:
        if tokens[0].upper() == "ROOT":
            raise cur.error(
                "expected MOTION after the hierarchy, got a second ROOT (one skeleton per file is supported)", cur.lineno
            )
        raise cur.error(f"expected MOTION, got {' '.join(tokens)!r}", cur.lineno)

    cur.next_tokens("'Frames: n'")
    m = _FRAMES.match(lines[cur.lineno - 1])
    try:
        num_frames = int(m.group(1)) if m else -1
    except ValueError:
        num_frames = -1
    if num_frames < 0:
        raise cur.error(f"expected 'Frames: n' with an integer n >= 0, got {lines[cur.lineno - 1].strip()!r}", cur.lineno)
    cur.next_tokens("'Frame Time: seconds'")
    m = _FRAME_TIME.match(lines[cur.lineno - 1])
    try:
        frame_time = float(m.group(1)) if m else float("nan")
    except ValueError:
        frame_time = float("nan")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise cur.error(f"expected 'Frame Time: seconds' with a number > 0, got {lines[cur.lineno - 1].strip()!r}", cur.lineno)

    num_channels = sum(len(c) for c in out["channels"])
    first = cur.i  # index of the first line after "Frame Time"
    body = [(k + 1, line) for k, line in enumerate(lines[first:], start=first) if line.strip()]
    if len(body) != num_frames:
        where = body[num_frames][0] if len(body) > num_frames else len(lines)
        raise cur.error(f"expected {num_frames} frame lines (Frames: {num_frames}), got {len(body)}", where)
    frames = np.empty((num_frames, num_channels), dtype=np.float64)
    for row, (lineno, line) in enumerate(body):
        parts = line.split()
        if len(parts) != num_channels:
            raise cur.error(f"expected {num_channels} channel values in frame {row}, got {len(parts)}", lineno)
        try:
            frames[row] = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise cur.error(f"expected numbers in frame {row}, got {bad!r}", lineno) from None
    if not np.all(np.isfinite(frames)):
        bad_row = int(np.flatnonzero(~np.all(np.isfinite(frames), axis=1))[0])
        raise cur.error(f"expected finite channel values in frame {bad_row}, got inf or nan", body[bad_row][0])
    clip = BvhClip(
        joint_names=out["names"],
        parents=np.asarray(out["parents"], dtype=np.int32),
        offsets=np.stack(out["offsets"]),
        channels=out["channels"],
        end_sites=out["end_sites"],
        frames=frames,
        frame_time_s=frame_time,
        source=str(path),
    )
    logger.debug(
        "read %s: %d joints, %d channels, %d frames at %.3g fps", path, clip.num_joints, num_channels, num_frames, clip.fps
    )
    return clip


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# ------------------------------------------------------------------------------------------------
# Euler angles
# ------------------------------------------------------------------------------------------------


def _axis_rotation(axis: int, angle_rad: np.ndarray) -> np.ndarray:
    """Rotations about a coordinate axis, shape (...,) -> (..., 3, 3), float64."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    r = np.zeros(np.shape(angle_rad) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


def _parse_order(order: str | tuple[str, ...]) -> list[int]:
    if isinstance(order, str):
        letters = list(order.upper())
    else:
        letters = [c[0].upper() for c in order]
    if not letters or any(c not in _AXIS for c in letters):
        raise ValueError(f"order must be axis letters like 'ZYX' or rotation channel names, got {order!r}")
    return [_AXIS[c] for c in letters]


def euler_matrices(angles_deg: np.ndarray, order: str | tuple[str, ...]) -> np.ndarray:
    """Rotation matrices ``R_c1(a1) @ R_c2(a2) @ ...`` of Euler angles in a given axis order.

    Args:
        angles_deg: Angles [deg], shape (..., K) with K = len(order).
        order: Axis letters (``"ZYX"``) or rotation channel names, first applied leftmost.

    Returns:
        Rotations, shape (..., 3, 3), float64.
    """
    axes = _parse_order(order)
    a = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    if a.shape[-1:] != (len(axes),):
        raise ValueError(f"angles_deg must have shape (..., {len(axes)}) for order {order!r}, got {a.shape}")
    r = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3)).copy()
    for k, axis in enumerate(axes):
        r = r @ _axis_rotation(axis, a[..., k])
    return r


def _wrap_near(angle: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``angle + 2 pi k`` closest to ``ref`` (radians)."""
    return angle - 2 * np.pi * np.round((angle - ref) / (2 * np.pi))


def euler_from_matrices(r: np.ndarray, order: str | tuple[str, ...], reference_deg: np.ndarray | None = None) -> np.ndarray:
    """Euler angles of rotations, the inverse of ``euler_matrices`` for three distinct axes.

    Of the two solutions (and their 360-degree repeats) the one closest to ``reference_deg`` is
    returned (pass the neighbouring frame's angles for continuous curves); without a reference the
    middle angle is in [-90, 90] and the others in (-180, 180].

    Args:
        r: Rotations, shape (..., 3, 3).
        order: Three distinct axis letters or rotation channel names.
        reference_deg: Angles [deg] to stay close to, shape (..., 3), or None.

    Returns:
        Angles [deg], shape (..., 3), float64.
    """
    axes = _parse_order(order)
    if len(axes) != 3 or len(set(axes)) != 3:
        raise ValueError(f"order must name three distinct axes, got {order!r}")
    i, j, k = axes
    s = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for cyclic orders (XYZ, YZX, ZXY)
    r = np.asarray(r, dtype=np.float64)
    b = np.arcsin(np.clip(s * r[..., i, k], -1.0, 1.0))
    a = np.arctan2(-s * r[..., j, k], r[..., k, k])
    c = np.arctan2(-s * r[..., i, j], r[..., i, i])
    first = np.stack([a, b, c], axis=-1)
    if reference_deg is None:
        return np.rad2deg(first)
    ref = np.deg2rad(np.asarray(reference_deg, dtype=np.float64))
    second = np.stack([a + np.pi, np.pi - b, c + np.pi], axis=-1)
    cands = [_wrap_near(x, ref) for x in (first, second)]
    d = [np.sum((x - ref) ** 2, axis=-1) for x in cands]
    return np.rad2deg(np.where((d[1] < d[0])[..., None], cands[1], cands[0]))


# ------------------------------------------------------------------------------------------------
# Per-frame joint transforms and forward kinematics
# ------------------------------------------------------------------------------------------------


def _rotation_channels(chans: tuple[str, ...]) -> tuple[list[int], str]:
    idx = [k for k, c in enumerate(chans) if c.endswith("rotation")]
    return idx, "".join(chans[k][0] for k in idx)


def local_rotations(clip: BvhClip) -> np.ndarray:
    """Local joint rotations per frame, ``R = R_c1 R_c2 R_c3`` in each joint's channel order.

    Returns:
        Rotations, shape (T, J, 3, 3), float64 (identity for joints without rotation channels).
    """
    t = clip.num_frames
    out = np.broadcast_to(np.eye(3), (t, clip.num_joints, 3, 3)).copy()
    starts = clip.channel_start
    for j, chans in enumerate(clip.channels):
        idx, order = _rotation_channels(chans)
        if idx:
            out[:, j] = euler_matrices(clip.frames[:, starts[j] + np.asarray(idx)], order)
    return out


def local_translations(clip: BvhClip) -> np.ndarray:
    """Local joint translations per frame, ``OFFSET + position channels`` [file units].

    Returns:
        Translations, shape (T, J, 3), float64.
    """
    out = np.broadcast_to(clip.offsets, (clip.num_frames, clip.num_joints, 3)).copy()
    starts = clip.channel_start
    for j, chans in enumerate(clip.channels):
        for k, c in enumerate(chans):
            if c.endswith("position"):
                out[:, j, _AXIS[c[0]]] += clip.frames[:, starts[j] + k]
    return out


def root_translation(clip: BvhClip) -> np.ndarray:
    """Root (joint 0) position per frame in the file's world frame [file units], shape (T, 3), float64."""
    return local_translations(clip)[:, 0].copy()


def bvh_forward_kinematics(clip: BvhClip) -> tuple[np.ndarray, np.ndarray]:
    """Global joint rotations and positions per frame.

    Returns:
        ``(rotations, positions)``: global frames ``G_j``, shape (T, J, 3, 3), float64, and joint
        positions [file units], shape (T, J, 3), float64.
    """
    rot_local = local_rotations(clip)
    trans = local_translations(clip)
    g = np.empty_like(rot_local)
    p = np.empty_like(trans)
    for j, parent in enumerate(clip.parents):  # parents first
        if parent < 0:
            g[:, j] = rot_local[:, j]
            p[:, j] = trans[:, j]
        else:
            g[:, j] = g[:, parent] @ rot_local[:, j]
            p[:, j] = p[:, parent] + np.einsum("tab,tb->ta", g[:, parent], trans[:, j])
    return g, p


def global_positions(clip: BvhClip) -> np.ndarray:
    """Global joint positions per frame [file units], shape (T, J, 3), float64."""
    return bvh_forward_kinematics(clip)[1]


def end_site_positions(clip: BvhClip) -> dict[int, np.ndarray]:
    """Global End Site positions per frame [file units]: ``{joint index: shape (T, 3) float64}``."""
    g, p = bvh_forward_kinematics(clip)
    return {j: p[:, j] + g[:, j] @ off for j, off in clip.end_sites.items()}


def skeleton_height(clip: BvhClip, frame: int = 0, axis: int = 1) -> float:
    """Vertical extent (max - min along ``axis``) of the joints and End Sites in one frame [file units].

    Use a standing frame (the added T-pose of CMU clips is frame 0).
    """
    if not -clip.num_frames <= frame < clip.num_frames:
        raise ValueError(f"frame must be in [0, {clip.num_frames}), got {frame}")
    one = slice_frames(clip, frame % clip.num_frames, frame % clip.num_frames + 1)
    pts = [global_positions(one)[0]] + [v[0][None] for v in end_site_positions(one).values()]
    y = np.concatenate(pts)[:, axis]
    return float(y.max() - y.min())


def estimate_scale(clip: BvhClip, standing_height_m: float = 1.7, frame: int = 0, skeleton_fraction: float = 0.85) -> float:
    """Metres per file unit, from the skeleton's height in a standing frame.

    The joints and End Sites of a mocap skeleton do not reach the crown of the head nor the
    soles: their vertical extent is taken as ``skeleton_fraction`` of the standing height
    (0.85 fits the CMU skeletons: their Head End Site sits about at the eyebrows). For the CMU
    clips this gives about ``CMU_UNIT_M`` for a 1.7 m actor.

    Args:
        clip: The clip (any units).
        standing_height_m: Assumed standing height of the actor [m].
        frame: A frame where the actor stands upright (frame 0 = the T-pose of CMU clips).
        skeleton_fraction: Skeleton extent / standing height.

    Returns:
        The scale [m per file unit].
    """
    if not standing_height_m > 0:
        raise ValueError(f"standing_height_m must be > 0, got {standing_height_m}")
    if not 0 < skeleton_fraction <= 1:
        raise ValueError(f"skeleton_fraction must be in (0, 1], got {skeleton_fraction}")
    h = skeleton_height(clip, frame)
    if not h > 0:
        raise ValueError(f"{clip.source}: skeleton height must be > 0 to estimate a scale, got {h}")
    return standing_height_m * skeleton_fraction / h


def scale_clip(clip: BvhClip, scale: float) -> BvhClip:
    """A copy with offsets, End Sites and position channels multiplied by ``scale`` (e.g. metres per unit)."""
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale}")
    frames = clip.frames.copy()
    starts = clip.channel_start
    for j, chans in enumerate(clip.channels):
        for k, c in enumerate(chans):
            if c.endswith("position"):
                frames[:, starts[j] + k] *= scale
    return replace(
        clip,
        offsets=clip.offsets * scale,
        end_sites={j: v * scale for j, v in clip.end_sites.items()},
        frames=frames,
        source=f"{clip.source} (x{scale:g})",
    )


def slice_frames(clip: BvhClip, start: int = 0, stop: int | None = None) -> BvhClip:
    """A copy keeping frames ``start:stop`` (Python slice semantics, must keep at least one frame)."""
    frames = clip.frames[start:stop]
    if len(frames) == 0:
        raise ValueError(f"frames {start}:{stop} must select at least one of the {clip.num_frames} frames, got none")
    return replace(clip, frames=frames.copy(), end_sites=dict(clip.end_sites))


def resample(clip: BvhClip, fps: float) -> BvhClip:
    """The clip resampled at ``fps`` frames per second over the same time span.

    New frame ``i`` is at ``i / fps`` for ``i = 0 .. floor(duration_s * fps)``. Rotations of joints
    with three rotation channels are slerped between the neighbouring frames and turned back into
    Euler angles (continuous with the linearly interpolated angles); joints with one or two
    rotation channels and all position channels are interpolated linearly. Original frames are
    reproduced exactly where new and old times coincide.

    Args:
        clip: The clip.
        fps: Target frame rate [1/s], > 0.

    Returns:
        A clip with the same skeleton, ``frame_time_s = 1 / fps``.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a finite number > 0, got {fps}")
    n_old = clip.num_frames
    n_new = int(math.floor(clip.duration_s * fps + 1e-6)) + 1
    pos = np.arange(n_new) / fps / clip.frame_time_s  # position in old frames
    pos = np.minimum(pos, n_old - 1)
    i0 = np.minimum(np.floor(pos + 1e-9).astype(np.int64), max(n_old - 2, 0))
    u = np.clip(pos - i0, 0.0, 1.0)
    u[np.abs(u) < 1e-9] = 0.0
    u[np.abs(u - 1) < 1e-9] = 1.0
    i1 = np.minimum(i0 + 1, n_old - 1)
    f0, f1 = clip.frames[i0], clip.frames[i1]
    out = f0 + u[:, None] * (f1 - f0)  # linear for every channel first
    starts = clip.channel_start
    for j, chans in enumerate(clip.channels):
        idx, order = _rotation_channels(chans)
        if len(idx) != 3 or len(set(order)) != 3:
            continue
        cols = starts[j] + np.asarray(idx)
        q0 = quat_from_matrix(euler_matrices(f0[:, cols], order))
        q1 = quat_from_matrix(euler_matrices(f1[:, cols], order))
        q = quat_slerp(q0, q1, u)
        ang = euler_from_matrices(matrix_from_quat(q), order, reference_deg=out[:, cols])
        ang = np.where((u == 0.0)[:, None], f0[:, cols], ang)
        ang = np.where((u == 1.0)[:, None], f1[:, cols], ang)
        out[:, cols] = ang
    logger.debug("resampled %s from %d frames at %.4g fps to %d at %.4g fps", clip.source, n_old, clip.fps, n_new, fps)
    return replace(clip, frames=out, frame_time_s=1.0 / fps, end_sites=dict(clip.end_sites))


# ------------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------------


def write_bvh(clip: BvhClip, path: str | os.PathLike, decimals: int = 6) -> None:
    """Write ``clip`` as a BVH file (atomically: a temporary file in the same folder, then renamed).

    ``read_bvh`` of the file gives the clip back (values rounded to ``decimals`` places).
    """
    fmt = f"{{:.{int(decimals)}f}}"
    num = lambda v: " ".join(fmt.format(float(x)) for x in v)  # noqa: E731
    lines = ["HIERARCHY"]
    kids = [clip.children(j) for j in range(clip.num_joints)]

    def block(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if clip.parents[j] < 0 else 'JOINT'} {clip.joint_names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {num(clip.offsets[j])}")
        lines.append(f"{pad}  CHANNELS {len(clip.channels[j])}" + "".join(f" {c}" for c in clip.channels[j]))
        for c in kids[j]:
            block(c, depth + 1)
        if j in clip.end_sites:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {num(clip.end_sites[j])}", f"{pad}  }}"])
        lines.append(pad + "}")

    for root in np.flatnonzero(clip.parents < 0):
        block(int(root), 0)
    lines += ["MOTION", f"Frames: {clip.num_frames}", f"Frame Time: {clip.frame_time_s:.8f}"]
    lines += [num(row) for row in clip.frames]
    with atomic_open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def clip_from_transforms(
    joint_names: list[str],
    parents: np.ndarray,
    heads_m: np.ndarray,
    transforms: np.ndarray,
    fps: float,
    *,
    tails_m: np.ndarray | None = None,
    unit_m: float = 1.0,
    order: str = "ZYX",
    rest_frame: bool = True,
    source: str = "",
) -> BvhClip:
    """A BVH clip of a skinned motion: the rig's rest pose as the zero-rotation pose (offsets: rest head
    minus parent head; the root's 0), each joint's rotation relative to its parent, the root's posed head
    as its position channels.

    Args:
        joint_names, parents: The rig's joints (parents first) and parent indices (-1: root), length J.
        heads_m: Rest joint heads [m], shape (J, 3).
        transforms: Rigid skinning transforms per frame [m], shape (T, J, 4, 4) (``Motion.sample``).
        fps: Frames per second of ``transforms``.
        tails_m: Rest bone tails [m], shape (J, 3), for the leaf joints' End Sites; None: no End Sites.
        unit_m: Metres per file unit (``CMU_UNIT_M`` for a file in CMU's units).
        order: Euler order of every joint's rotation channels (CMU: ``ZYX``).
        rest_frame: Put the rest pose first, as the CMU conversions do (``retarget_bvh``'s
            ``rest_frame=0, start_frame=1``).

    Returns:
        A clip with six channels at the root and three rotation channels at every other joint.
    """
    heads = np.asarray(heads_m, np.float64)
    s = np.asarray(transforms, np.float64)
    parents = np.asarray(parents, np.int32)
    if s.ndim != 4 or s.shape[1:] != (len(joint_names), 4, 4) or heads.shape != (len(joint_names), 3):
        raise ValueError(f"transforms must have shape (T, {len(joint_names)}, 4, 4) and heads_m ({len(joint_names)}, 3), "
                         f"got {s.shape} and {heads.shape}")
    if rest_frame:
        s = np.concatenate([np.broadcast_to(np.eye(4), (1,) + s.shape[1:]), s])
    offsets = np.where(parents[:, None] >= 0, heads - heads[np.maximum(parents, 0)], 0.0)  # the root: 0, as CMU's
    g = s[..., :3, :3]
    rot_channels = tuple(f"{a}rotation" for a in order)
    cols, channels = [], []
    for j, p in enumerate(parents):
        local = g[:, j] if p < 0 else np.swapaxes(g[:, p], -1, -2) @ g[:, j]
        ang = np.empty((len(s), 3))
        for t in range(len(s)):  # each frame's angles continuous with the last one's (no 360-degree jumps)
            ang[t] = euler_from_matrices(local[t], order, reference_deg=None if t == 0 else ang[t - 1])
        if p < 0:
            root = (g[:, j] @ heads[j] + s[:, j, :3, 3]) / unit_m
            channels.append(("Xposition", "Yposition", "Zposition") + rot_channels)
            cols.append(np.concatenate([root, ang], axis=1))
        else:
            channels.append(rot_channels)
            cols.append(ang)
    end_sites = {}
    if tails_m is not None:
        tails = np.asarray(tails_m, np.float64)
        end_sites = {j: (tails[j] - heads[j]) / unit_m for j in range(len(parents)) if not np.any(parents == j)}
    return BvhClip(list(joint_names), parents, offsets / unit_m, channels, end_sites, np.concatenate(cols, axis=1),
                   1.0 / float(fps), source or "clip_from_transforms")
