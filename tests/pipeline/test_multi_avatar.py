"""Several avatars in one scene, each with its own motion and kinematic grid."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.cache import scene_cache_key
from pipeline.config import ConfigError, config_from_dict, config_to_dict, load_config
from pipeline.run import run
from pipeline.scene_build import prepare_scene


def _two(gap_m: float, frames: int = 20, contact: str = "multi_field", settle_time_s=None) -> dict:
    """Avatar 0 punches straight ahead (+z); avatar 1 stands ``gap_m`` in front of it, facing it (the paper's
    free response unless ``settle_time_s`` is given)."""
    return {"avatars": [
        {"avatar": {"num_gaussians": 1500}, "motion": {"name": "punch", "params": {"side": "right", "duration_s": 1.2}}},
        {"avatar": {"num_gaussians": 1500, "position_m": [-0.2, 0.0, gap_m], "yaw_deg": 180.0},
         "motion": {"name": "idle", "params": {"duration_s": 1.2}}}],
        "sim": {"frames": frames, "dx_m": 0.05, "contact": contact, "domain_margin_m": 0.3, "settle_time_s": settle_time_s},
        "render": {"enabled": False}}


def test_each_avatar_gets_its_particles_rig_field_and_render_group():
    cfg = config_from_dict(_two(0.6, frames=2))
    scene = prepare_scene(cfg)
    assert [a.name for a in scene.avatars] == ["anny0", "anny1"]
    assert [a.rig for a in scene.avatars] == [0, 1]
    r0, r1 = scene.rigs
    n0, n1 = len(r0.driven_particles), len(r1.driven_particles)  # each avatar one block of rows, in any order within it
    assert np.array_equal(np.sort(r0.driven_particles), np.arange(n0)) and np.array_equal(np.sort(r1.driven_particles), n0 + np.arange(n1))
    p = scene.particles
    np.testing.assert_array_equal(p.kinematic_field[r1.driven_particles], 1)
    np.testing.assert_array_equal(p.contact_field[r0.driven_particles], 0)
    np.testing.assert_array_equal(p.contact_field[r1.driven_particles], 1)
    assert [g.rig for g in scene.render_groups] == [0, 1]
    # avatar 1 stands 0.6 m ahead, turned to face avatar 0
    x1 = p.positions[r1.driven_particles]
    assert abs(float(np.median(x1[:, 2])) - 0.6) < 0.05
    np.testing.assert_allclose(scene.target_positions(1, 0), x1[: scene.avatars[1].num_surface], atol=1e-5)


def test_a_punch_moves_the_avatar_it_reaches_and_no_other(tmp_path):
    results = {}
    for gap in (0.6, 1.2):
        cfg = config_from_dict(_two(gap))
        out = tmp_path / f"gap{gap}"
        run(cfg, out, progress=False)
        results[gap] = json.load(open(f"{out}/metrics.json"))["avatars"]
    hit = np.array(results[0.6][1]["mean_m"])
    assert hit[:14].max() < 2e-4  # untouched until the fist arrives (strike at 0.675 s = frame 20)
    assert hit[-1] > 0.005  # then pushed
    assert np.all(np.diff(hit[14:]) > 0)
    assert max(results[1.2][1]["mean_m"]) < 1e-5  # out of reach: nothing happens
    assert max(results[1.2][0]["mean_m"]) < 1e-3  # and the puncher follows its pose
    assert results[0.6][1]["root_offset_m"][-1] > 1e-3  # the one hit is moved as a whole too
    # with the pose servo the same hit deflects the struck avatar, which then returns toward its pose
    run(config_from_dict(_two(0.6, frames=30, settle_time_s=0.1)), tmp_path / "servo", progress=False)
    servo = np.array(json.load(open(tmp_path / "servo" / "metrics.json"))["avatars"][1]["mean_m"])
    assert servo.max() > 0.002 and servo[-1] < 0.7 * servo.max(), servo


def test_avatars_and_avatar_sections_exclude_each_other_and_round_trip(tmp_path):
    with pytest.raises(ConfigError, match="give either the avatar and motion sections"):
        config_from_dict({"avatar": {"num_gaussians": 2000}, **_two(0.6)})
    with pytest.raises(ConfigError, match=r"avatars\[1\].avatar.num_gaussians: must be > 0, got 0"):
        bad = _two(0.6)
        bad["avatars"][1]["avatar"]["num_gaussians"] = 0
        config_from_dict(bad)
    with pytest.raises(ConfigError, match=r"avatars\[0\].motion.path: required for"):
        config_from_dict({"avatars": [{"motion": {"type": "bvh"}}]})
    cfg = config_from_dict(_two(0.6))
    again = config_from_dict(config_to_dict(cfg))
    assert again == cfg and "avatar" not in config_to_dict(cfg)
    assert "avatars" not in config_to_dict(config_from_dict({}))
    other = _two(0.7)
    assert scene_cache_key(config_from_dict(other)) != scene_cache_key(cfg)
    (tmp_path / "clip.bvh").write_text("not read here")
    (tmp_path / "two.yaml").write_text("avatars:\n  - motion: {type: bvh, path: clip.bvh}\n")
    loaded = load_config(tmp_path / "two.yaml")
    assert loaded.avatars[0].motion.path == str((tmp_path / "clip.bvh").resolve())
