"""The paper's avatar-to-avatar scenes (configs/avatar_push.yaml, avatar_strike.yaml, high_five.yaml), each
with its measured claim, at reduced size on the CPU (1500 Gaussians per avatar, a 5 cm grid, no render)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.config import load_config
from pipeline.run import run

REPO = Path(__file__).resolve().parents[2]
SMALL = ["avatars.0.avatar.num_gaussians=1500", "avatars.1.avatar.num_gaussians=1500", "sim.dx_m=0.05",
         "sim.wave_safety=0.7", "sim.domain_margin_m=0.3", "sim.device=cpu", "render.enabled=false", "eval.frames=[]"]


def _run(name: str, tmp_path, *overrides: str) -> list[dict]:
    cfg = load_config(REPO / "configs" / f"{name}.yaml", SMALL + list(overrides))
    return run(cfg, tmp_path / name, progress=False).metrics["avatars"]


def _assert_exchanged_both_ways(avatars: list[dict], min_impulse_ns: float) -> np.ndarray:
    """The momentum each avatar received from the other through multi-field contact: equal and opposite
    within 5 %, over the run and in every frame, and pointing from avatar 0 to avatar 1 (+z)."""
    per_frame = [np.array(a["contact_impulse_Ns"]) for a in avatars]
    total = [np.array(a["contact_impulse_total_Ns"]) for a in avatars]
    np.testing.assert_allclose(total[0], per_frame[0].sum(0), atol=1e-6)
    j = max(np.linalg.norm(total[0]), np.linalg.norm(total[1]))
    assert j > min_impulse_ns, total
    assert np.linalg.norm(total[0] + total[1]) <= 0.05 * j, total
    peak = np.linalg.norm(per_frame[1], axis=1).max()
    assert np.linalg.norm(per_frame[0] + per_frame[1], axis=1).max() <= 0.05 * peak
    assert total[1][2] > 0.8 * np.linalg.norm(total[1]), total[1]  # the struck avatar is pushed away, along +z
    return total[1]


def _assert_moved_and_settled(root_offset_m: list[float], min_peak_m: float) -> tuple[float, float]:
    """The root moves at least ``min_peak_m`` off its pose, then comes back to a third of its peak."""
    r = np.array(root_offset_m)
    peak = int(r.argmax())
    assert r[peak] >= min_peak_m, r
    assert 0 < peak < len(r) - 5 and r[-1] <= r[peak] / 3.0, r
    return float(r[peak]), float(r[-1])


def test_avatar_push_moves_the_other_who_settles_and_momentum_is_exchanged_both_ways(tmp_path):
    # a stiff pusher (avatar.settle_time_s 0.05 s, response_time_s 5 ms) and a compliant target (0.3 s): measured
    # 5.9 cm at frame 28, 1.4 cm at frame 66, impulse 27 N s (3.3 cm and 17 N s without the response time)
    avatars = _run("avatar_push", tmp_path, "sim.frames=66")
    _assert_exchanged_both_ways(avatars, min_impulse_ns=20.0)
    _assert_moved_and_settled(avatars[1]["root_offset_m"], min_peak_m=0.045)
    # before the hands arrive (frame ~18) only the 5 cm grid's reach between the resting bodies (1.7 mm)
    assert max(avatars[1]["root_offset_m"][:15]) < 0.003


def test_avatar_strike_moves_the_other_who_settles_and_momentum_is_exchanged_both_ways(tmp_path):
    # a stiff fist (response_time_s 5 ms) with the torso's weight behind it (lean_deg 15: the fist 8.6 cm deeper at
    # the strike) brings ~14 N s; the compliant target's servo (0.3 s) bounds its root to ~J tau / (e M): measured
    # 3.4 cm at frame 24 (2.1 cm without the lean, 1.0 cm without the response time either), 0.6 cm at 66
    avatars = _run("avatar_strike", tmp_path, "sim.frames=66")
    _assert_exchanged_both_ways(avatars, min_impulse_ns=10.0)
    _assert_moved_and_settled(avatars[1]["root_offset_m"], min_peak_m=0.03)
    assert max(avatars[1]["root_offset_m"][:12]) < 0.002  # untouched before the fist arrives (frame ~14)


def _cmu_style_punch(path: Path, noisy_fingers: bool = True) -> Path:
    """The strike's punch as a CMU-style BVH clip, as a mocap user would bring one: CMU joint names (the index
    fingers ``*HandIndex1``), CMU units, 120 fps, a rest T-pose as frame 0, and finger / thumb channels full of
    noise (uniform in +-180 deg every frame, like broken finger markers)."""
    from gaussians.avatars.anny import cached_anny_avatar
    from gaussians.motion.bvh import CMU_UNIT_M, clip_from_transforms, write_bvh
    from gaussians.motion.procedural import procedural_motion

    cfg = load_config(REPO / "configs" / "avatar_strike.yaml")
    rig = cached_anny_avatar().rig
    motion = procedural_motion("punch", rig, **cfg.avatars[0].motion.params)
    names = [{"LeftHandFinger1": "LeftHandIndex1", "RightHandFinger1": "RightHandIndex1"}.get(n, n) for n in rig.joint_names]
    times = np.arange(0.0, motion.duration_s + 1e-9, 1.0 / 120.0)
    clip = clip_from_transforms(names, rig.parents, rig.heads, motion.sample(times), 120.0, tails_m=rig.tails,
                                unit_m=CMU_UNIT_M)
    if noisy_fingers:
        rng = np.random.default_rng(0)
        for name in ("LeftFingerBase", "LeftHandIndex1", "LThumb", "RightFingerBase", "RightHandIndex1", "RThumb"):
            c0 = clip.channel_start[clip.index(name)]
            clip.frames[1:, c0 : c0 + 3] = rng.uniform(-180.0, 180.0, (clip.num_frames - 1, 3))
    write_bvh(clip, path)
    return path


def test_a_cmu_style_strike_clip_drives_the_striker(tmp_path, caplog):
    """``avatar_strike`` with its striker driven by a CMU-style mocap clip of the punch (noisy fingers) instead of
    the procedural motion: the fingers are taken as noise and ignored (a warning names them), the hand stays a
    hand, and the strike lands as with the procedural punch (3.4 cm at this size, test above; the clip's hand is
    open, its fingers at their reference pose)."""
    clip = _cmu_style_punch(tmp_path / "punch.bvh")
    with caplog.at_level("WARNING"):
        avatars = _run("avatar_strike", tmp_path, "sim.frames=66", "avatars.0.motion.type=bvh",
                       f"avatars.0.motion.path={clip}", "avatars.0.motion.params={}")
    assert "taken as noise and ignored" in caplog.text and "RightFingerBase" in caplog.text
    _assert_exchanged_both_ways(avatars, min_impulse_ns=10.0)
    _assert_moved_and_settled(avatars[1]["root_offset_m"], min_peak_m=0.028)
    assert max(avatars[1]["root_offset_m"][:12]) < 0.002
    assert max(avatars[0]["mean_m"]) < 0.01, max(avatars[0]["mean_m"])  # the striker's hand follows its clip


def test_high_five_hands_meet_and_neither_passes_through_the_other(tmp_path):
    avatars = _run("high_five", tmp_path, "sim.frames=36")
    a = avatars[0]
    gap, target = np.array(a["hand_gap_m"]), np.array(a["hand_gap_target_m"])
    sep, sep_target = np.array(a["hand_separation_m"]), np.array(a["hand_separation_target_m"])
    assert len(gap) == 37 and np.array_equal(gap, avatars[1]["hand_gap_m"])
    # The commanded motions alone would drive the hands into each other, and their centres past each other ...
    assert target.min() < -0.01 and sep_target.min() < 0.0, (target, sep_target)
    # ... the simulated hands meet (contact, an impulse each way) but never overlap or cross.
    assert gap.min() >= 0.0 and sep.min() > 0.0, (gap, sep)
    assert gap[20:32].min() < 0.05  # they do come together
    _assert_exchanged_both_ways(avatars, min_impulse_ns=0.2)
