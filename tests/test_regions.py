"""Materials by body region: labels from skinning weights, config overrides, validation."""

import numpy as np
import pytest

from gaussians import ParticleKind
from gaussians.regions import REGION_NAMES, label_regions
from pipeline.config import ConfigError, config_from_dict, load_config
from pipeline.scene import prepare_scene
from sim.materials import MATERIALS


def test_labels_follow_the_most_weighted_joint():
    names = ["Hips", "LeftUpLeg", "Head", "Tail"]
    idx = np.array([[0, 1], [1, 0], [2, 0], [3, 0]], np.int32)
    w = np.array([[0.9, 0.1], [0.6, 0.4], [1.0, 0.0], [0.7, 0.3]], np.float32)
    labels = [REGION_NAMES[r] for r in label_regions(idx, w, names)]
    assert labels == ["torso", "left_leg", "head", "other"]


def test_region_materials_reach_the_particles():
    cfg = load_config(overrides=["avatar.num_gaussians=2000", "sim.dx_m=0.05", "sim.frames=2", "eval.frames=[2]",
                                 "material.regions={torso: {youngs_modulus_pa: 3.0e4, model: neo_hookean}, "
                                 "head: {density_kgpm3: 1100.0}}"])
    scene = prepare_scene(cfg)
    p = scene.particles
    rig = scene.rigs[0]
    n = len(rig.driven_particles)
    torso = np.isclose(p.youngs_modulus[:n], 3.0e4)
    assert 0.2 < torso.mean() < 0.6  # the torso is a good share of the body, not all of it
    assert np.all(p.material[:n][torso] == MATERIALS["neo_hookean"])
    assert np.all(p.material[:n][~torso] == MATERIALS["fixed_corotated"])
    assert np.any(np.isclose(p.densities[:n], 1100.0))
    bones = np.zeros(n, bool)
    bones[rig.bone_particles] = True
    assert np.all(np.isclose(p.youngs_modulus[:n][bones], 1e5))  # bone particles keep the bone modulus


def test_region_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"material.regions.belly: unknown region"):
        config_from_dict({"material": {"regions": {"belly": {"youngs_modulus_pa": 1.0}}}})
    with pytest.raises(ConfigError, match=r"material.regions.torso.stiffness: unknown key"):
        config_from_dict({"material": {"regions": {"torso": {"stiffness": 1.0}}}})
    with pytest.raises(ConfigError, match=r"material.regions.torso.model: must be one of"):
        config_from_dict({"material": {"regions": {"torso": {"model": "rubber"}}}})


def test_attenuated_region_is_driven_weakly():
    import warp as wp

    from sim import KinematicDriver, KinematicRig

    canonical = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]], np.float32)
    targets = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1, 1))
    targets[1, 0, 0, 3] = 0.02  # the target moves 2 cm in x over the frame
    scale = np.array([1.0, 0.5, 0.0, 1.0], np.float32)
    rig = KinematicRig(np.arange(4, dtype=np.int32), canonical, np.zeros((4, 1), np.int32), np.ones((4, 1), np.float32),
                       np.array([-1], np.int32), np.arange(4, dtype=np.int32), np.zeros(4, np.int32), targets,
                       kinematic_scale=scale)
    driver = KinematicDriver([rig], 0.02, 0.0, wp.get_device("cpu"))
    state = type("S", (), {})()
    state.x = wp.array(canonical, dtype=wp.vec3, device="cpu")
    state.v = wp.zeros(4, dtype=wp.vec3, device="cpu")
    state.kinematic_velocity = wp.zeros(4, dtype=wp.vec3, device="cpu")
    driver.update(0, state)
    np.testing.assert_allclose(state.kinematic_velocity.numpy()[:, 0], scale * 1.0, atol=1e-5)  # 2 cm / 0.02 s
