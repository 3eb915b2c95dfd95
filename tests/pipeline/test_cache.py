"""The prepared-scene cache: hit on the same inputs, miss when a scene-shaping input changes."""

import numpy as np

from pipeline.cache import prepare_scene_cached, scene_cache_key
from pipeline.config import load_config

SMALL = ["avatar.num_gaussians=2000", "sim.dx_m=0.05", "sim.frames=2", "eval.frames=[2]"]


def test_key_ignores_solver_settings_and_follows_scene_inputs():
    base = scene_cache_key(load_config(overrides=SMALL))
    assert scene_cache_key(load_config(overrides=SMALL + ["sim.method=basic", "sim.substeps=7"])) == base
    assert scene_cache_key(load_config(overrides=SMALL + ["render.width=64"])) == base
    assert scene_cache_key(load_config(overrides=SMALL + ["objects.0.mass_kg=8"])) != base
    assert scene_cache_key(load_config(overrides=SMALL + ["sim.dx_m=0.04"])) != base


def test_second_preparation_is_a_cache_hit_with_identical_arrays(tmp_path):
    cfg = load_config(overrides=SMALL)
    first, hit1 = prepare_scene_cached(cfg, tmp_path)
    second, hit2 = prepare_scene_cached(cfg, tmp_path)
    assert (hit1, hit2) == (False, True)
    assert len(list(tmp_path.glob("scene-*.npz"))) == 1
    np.testing.assert_array_equal(first.particles.positions, second.particles.positions)
    np.testing.assert_array_equal(first.rigs[0].targets, second.rigs[0].targets)


def test_a_truncated_entry_is_prepared_again(tmp_path):
    from pipeline.cache import scene_cache_path

    cfg = load_config(overrides=SMALL)
    first, _ = prepare_scene_cached(cfg, tmp_path)
    path = scene_cache_path(tmp_path, scene_cache_key(cfg))
    path.write_bytes(path.read_bytes()[:5000])  # a run killed while writing it elsewhere, or a copy cut short
    again, hit = prepare_scene_cached(cfg, tmp_path)
    assert not hit
    np.testing.assert_array_equal(again.particles.positions, first.particles.positions)
    assert prepare_scene_cached(cfg, tmp_path)[1]  # the entry was rewritten whole
