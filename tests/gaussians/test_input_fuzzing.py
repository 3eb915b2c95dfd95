"""Fuzzed inputs (hypothesis): broken PLY, BVH and AMASS files and configs are either read into valid, finite
data or rejected with a ``ValueError`` / ``ConfigError`` naming the file (and the field), never another
exception (a traceback for the user). A few hundred examples in the default run; ``-m slow`` runs ten
times as many."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gaussians.core.ply import read_ply, write_ply
from gaussians.core.types import GaussianCloud
from gaussians.motion.amass import read_amass
from gaussians.motion.bvh import read_bvh
from pipeline.config import ConfigError, config_from_dict

BVH_CLIP = Path(__file__).resolve().parents[3] / "shared" / "data" / "bvh" / "02_01_walk.bvh"
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                          HealthCheck.too_slow])
SLOW = settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                           HealthCheck.too_slow])
PROFILES = [pytest.param(FAST, id="fast"), pytest.param(SLOW, id="slow", marks=pytest.mark.slow)]


def _accepted_or_named(read, path: Path, check) -> None:
    """``read(path)`` returns data that passes ``check``, or raises ``ValueError`` naming ``path``."""
    try:
        data = read(path)
    except ValueError as e:
        assert str(path) in str(e) or path.name in str(e), str(e)
        return
    check(data)


def _write_npz(path: Path, arrays: dict, cut: float | None) -> Path:
    """``arrays`` saved as ``.npz`` at ``path``, truncated to the fraction ``cut`` of its bytes (None: whole)."""
    np.savez(path, **arrays)
    if cut is not None:
        data = path.read_bytes()
        path.write_bytes(data[: int(cut * len(data))])
    return path


# ----------------------------------------------------------------------------------------- PLY

def _cloud(n: int, k: int, rng) -> GaussianCloud:
    return GaussianCloud(rng.normal(size=(n, 3)).astype(np.float32), rng.normal(-4, 1, (n, 3)).astype(np.float32),
                         rng.normal(size=(n, 4)).astype(np.float32), rng.normal(size=n).astype(np.float32),
                         rng.normal(size=(n, k, 3)).astype(np.float32))


def _check_cloud(c: GaussianCloud) -> None:
    for a in (c.means, c.log_scales, c.quats, c.opacity_logits, c.sh):
        assert np.all(np.isfinite(a))
    assert not np.any(np.all(c.quats == 0, axis=1))
    assert np.all(np.abs(c.log_scales) <= 40.0)  # scales (and their squares) finite in float32


_HEADER_EDITS = [
    ("element vertex (\\d+)", lambda m: f"element vertex {int(m.group(1)) + 3}"),  # more rows than the data
    ("element vertex (\\d+)", lambda m: "element vertex -2"),
    ("property float rot_0\n", lambda m: ""),  # a missing property
    ("property float opacity\n", lambda m: "property float opacity\nproperty float extra\n"),  # an extra one
    ("property float f_rest_0\n", lambda m: ""),  # a wrong SH count
    ("binary_little_endian", lambda m: "binary_big_endian"),
    ("format binary_little_endian 1.0", lambda m: "format ascii 1.0"),
    ("ply\n", lambda m: "plx\n"),
]


@pytest.mark.parametrize("profile", PROFILES)
def test_broken_ply_files_are_read_or_named(tmp_path, profile):
    @profile
    @given(n=st.integers(1, 6), k=st.sampled_from([1, 4]), seed=st.integers(0, 2**16),
           cut=st.one_of(st.none(), st.floats(0.0, 1.0)), edit=st.one_of(st.none(), st.sampled_from(range(len(_HEADER_EDITS)))),
           poison=st.one_of(st.none(), st.tuples(st.sampled_from(["means", "log_scales", "quats", "opacity_logits", "sh"]),
                                                 st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e30, -1e30, 300.0]))))
    def case(n, k, seed, cut, edit, poison):
        rng = np.random.default_rng(seed)
        cloud = _cloud(n, k, rng)
        if poison is not None:
            field, value = poison
            arr = getattr(cloud, field)
            arr.reshape(-1)[rng.integers(arr.size)] = value
            if field == "quats" and value == 0.0:
                arr[rng.integers(n)] = 0.0
        path = tmp_path / "case.ply"
        try:
            write_ply(path, cloud)
        except ValueError:
            return  # the writer refuses what it cannot write
        data = path.read_bytes()
        if edit is not None:
            header, sep, body = data.partition(b"end_header\n")
            pattern, repl = _HEADER_EDITS[edit]
            header = re.sub(pattern, repl, header.decode("ascii"), count=1).encode("ascii")
            data = header + sep + body
        if cut is not None:
            data = data[: int(cut * len(data))]
        path.write_bytes(data)
        _accepted_or_named(read_ply, path, _check_cloud)

    case()


# ----------------------------------------------------------------------------------------- BVH

def _check_clip(clip) -> None:
    assert len(clip.joint_names) == len(clip.parents) == len(clip.offsets) >= 1
    assert np.all(np.isfinite(clip.offsets)) and np.all(np.isfinite(clip.frames))
    assert clip.frames.ndim == 2 and clip.frames.shape[1] == sum(len(c) for c in clip.channels)
    assert clip.frame_time_s > 0 and math.isfinite(clip.frame_time_s)


_BVH_TEXT = BVH_CLIP.read_text()[:200_000] if BVH_CLIP.is_file() else None


@pytest.mark.skipif(_BVH_TEXT is None, reason=f"{BVH_CLIP} absent (../shared/data, see its README)")
@pytest.mark.parametrize("profile", PROFILES)
def test_broken_bvh_files_are_read_or_named(tmp_path, profile):
    lines = _BVH_TEXT.splitlines()
    motion = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    text = "\n".join(lines[: motion + 3 + 20]) + "\n"  # the hierarchy and 20 frames
    tokens = [m.span() for m in re.finditer(r"-?\d+\.?\d*(?:e-?\d+)?", text)]

    @profile
    @given(cut=st.one_of(st.none(), st.floats(0.0, 1.0)),
           swaps=st.lists(st.tuples(st.integers(0, len(tokens) - 1),
                                    st.sampled_from(["abc", "nan", "inf", "1e400", "-1e40", "", "1.2.3", "0x10"])),
                          max_size=3),
           drop=st.one_of(st.none(), st.sampled_from(["CHANNELS", "OFFSET", "Frames:", "Frame Time:", "}", "End Site"])),
           frames=st.one_of(st.none(), st.sampled_from([0, 1, 19, 21, 1000, -1])))
    def case(cut, swaps, drop, frames):
        t = text
        for index, value in sorted(swaps, reverse=True):
            a, b = tokens[index]
            if b <= len(t):
                t = t[:a] + value + t[b:]
        if drop is not None:
            t = "\n".join(ln for i, ln in enumerate(t.split("\n")) if not (drop in ln and i % 3 == 0))
        if frames is not None:
            t = re.sub(r"Frames:\s*\d+", f"Frames: {frames}", t)
        if cut is not None:
            t = t[: int(cut * len(t))]
        path = tmp_path / "case.bvh"
        path.write_text(t)
        _accepted_or_named(read_bvh, path, _check_clip)

    case()


# ----------------------------------------------------------------------------------------- AMASS

@pytest.mark.parametrize("profile", PROFILES)
def test_broken_amass_files_are_read_or_named(tmp_path, profile):
    @profile
    @given(frames=st.integers(0, 4), width=st.sampled_from([66, 72, 156, 165, 3, 0]),
           drop=st.one_of(st.none(), st.sampled_from(["poses", "trans", "mocap_framerate"])),
           rate=st.sampled_from([120.0, 0.0, -30.0, math.nan, math.inf]),
           poison=st.sampled_from([None, math.nan, math.inf]), dtype=st.sampled_from(["f8", "f4", "i4", "U3"]),
           cut=st.one_of(st.none(), st.floats(0.0, 1.0)))
    def case(frames, width, drop, rate, poison, dtype, cut):
        poses = np.zeros((frames, width))
        if poison is not None and poses.size:
            poses.reshape(-1)[0] = poison
        arrays = {"poses": poses.astype(dtype) if dtype != "U3" else poses.astype(str),
                  "trans": np.zeros((frames, 3)), "mocap_framerate": np.array(rate), "betas": np.zeros(16)}
        if drop is not None:
            arrays.pop(drop)
        path = _write_npz(tmp_path / "case.npz", arrays, cut)

        def check(clip):
            assert clip.num_frames >= 1 and np.all(np.isfinite(clip.poses)) and np.all(np.isfinite(clip.trans))

        _accepted_or_named(read_amass, path, check)

    case()


# ----------------------------------------------------------------------------------------- configs

_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=6), st.sampled_from(["nan", "inf", "-1e400", "auto", "cuda:7", "inherit"]),
                    st.lists(st.floats(-1e3, 1e3), max_size=4), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))
_KEYS = {
    "sim": ["dx_m", "frames", "frame_dt_s", "substeps", "method", "contact", "settle_time_s", "skip_idle",
            "checkpoint_every_frames", "domain_upper_m", "max_speed_mps", "device", "nonsense_key"],
    "avatar": ["type", "num_gaussians", "position_m", "yaw_deg", "settle_time_s", "rig", "bogus"],
    "motion": ["type", "name", "params", "fps", "path"],
    "material": ["youngs_modulus_pa", "poisson_ratio", "model", "regions"],
    "render": ["width", "height", "cameras", "background"],
    "eval": ["frames"],
}


@pytest.mark.parametrize("profile", PROFILES)
def test_broken_configs_are_accepted_or_rejected_with_the_key(profile):
    sections = st.sampled_from(sorted(_KEYS))

    @profile
    @given(st.lists(st.tuples(sections, st.integers(0, 20), _VALUES), min_size=1, max_size=4),
           st.sampled_from([None, [], "objects", [{"type": "sphere", "radius_m": -1}], [{"type": "cube"}]]))
    def case(entries, objects):
        data: dict = {}
        for section, index, value in entries:
            key = _KEYS[section][index % len(_KEYS[section])]
            data.setdefault(section, {})[key] = value
        if objects is not None:
            data["objects"] = objects
        try:
            cfg = config_from_dict(data)
        except ConfigError as e:
            text = str(e)
            assert "\n" in text and any(f"{s}." in text or s in text for s in list(data) + ["objects"]), text
            return
        assert cfg.sim.frames >= 1 and cfg.sim.dx_m > 0 and math.isfinite(cfg.sim.dx_m)

    case()


# ----------------------------------------------------------------------------------------- templates

def _template_arrays() -> dict:
    rest = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
    rest[1, 1, 3] = 0.5
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    return {"format_version": np.int32(1), "joint_names": np.array(["root", "spine"]), "parents": np.array([-1, 0], np.int32),
            "rest_transforms": rest, "tails": np.array([[0, 0.5, 0], [0, 1, 0]], np.float32), "vertices": vertices,
            "faces": np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]], np.int32),
            "skin_indices": np.array([[0, 1]] * 4, np.int32), "skin_weights": np.array([[0.5, 0.5]] * 4, np.float32)}


@pytest.mark.parametrize("profile", PROFILES)
def test_broken_template_files_are_read_or_named(tmp_path, profile):
    from gaussians.avatars.ply_template import read_template
    from gaussians.avatars.rig_io import RIG_FORMAT_VERSION

    base = _template_arrays()
    base["format_version"] = np.int32(RIG_FORMAT_VERSION)
    keys = sorted(base)

    @profile
    @given(drop=st.one_of(st.none(), st.sampled_from(keys)),
           change=st.one_of(st.none(), st.tuples(st.sampled_from(keys), st.sampled_from(
               ["nan", "shape", "big_index", "negative_index", "text", "empty"]))),
           cut=st.one_of(st.none(), st.floats(0.0, 1.0)))
    def case(drop, change, cut):
        arrays = {k: v.copy() for k, v in base.items()}
        if change is not None:
            key, how = change
            a = arrays[key]
            if how == "nan" and a.dtype.kind == "f":
                a.reshape(-1)[0] = np.nan
            elif how == "shape":
                arrays[key] = a.reshape(-1)[: max(a.size - 1, 0)]
            elif how in ("big_index", "negative_index") and a.dtype.kind == "i" and a.size:
                a.reshape(-1)[0] = 10**6 if how == "big_index" else -5
            elif how == "text":
                arrays[key] = np.array(["x"] * max(a.size, 1))
            elif how == "empty":
                arrays[key] = a[:0] if a.ndim else np.array([], a.dtype)
        if drop is not None:
            arrays.pop(drop)
        path = _write_npz(tmp_path / "template.npz", arrays, cut)

        def check(t):
            assert np.all(np.isfinite(t.vertices)) and np.all(np.isfinite(t.skin_weights))
            assert t.faces.min() >= 0 and t.faces.max() < len(t.vertices)
            assert t.skin_indices.min() >= 0 and t.skin_indices.max() < len(t.rig)

        _accepted_or_named(read_template, path, check)

    case()
