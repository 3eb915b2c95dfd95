"""Materials by body region: labels from skinning weights, config overrides, validation."""

import numpy as np
import pytest

from gaussians.avatars.regions import REGION_NAMES, label_regions
from pipeline.config import ConfigError, config_from_dict, load_config
from pipeline.scene_build import prepare_scene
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


def test_belly_is_the_front_of_the_torso_between_hips_and_chest():
    from gaussians.avatars.anny import cached_anny_avatar

    av = cached_anny_avatar()
    x = av.cloud.means
    plain = label_regions(av.skin_indices, av.skin_weights, av.rig.joint_names)
    region = label_regions(av.skin_indices, av.skin_weights, av.rig.joint_names, positions=x, heads=av.rig.heads)
    belly = region == REGION_NAMES.index("belly")
    assert not np.any(plain == REGION_NAMES.index("belly"))
    assert np.all(plain[belly] == REGION_NAMES.index("torso"))
    h = av.rig.heads
    hips, chest = h[av.rig.index("Hips")], h[av.rig.index("Spine1")]
    assert np.all((x[belly, 1] > hips[1]) & (x[belly, 1] < chest[1]) & (x[belly, 2] > hips[2] - 0.05))
    torso = plain == REGION_NAMES.index("torso")
    assert 0.1 < belly.sum() / torso.sum() < 0.5  # a part of the torso, facing forward
    assert np.mean(x[belly, 2]) > np.mean(x[torso & ~belly, 2]) + 0.03


def test_region_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"material.regions.tummy: unknown region"):
        config_from_dict({"material": {"regions": {"tummy": {"youngs_modulus_pa": 1.0}}}})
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
    # the particles get the scaled drive; the kinematic grid keeps the full commanded 2 cm / 0.02 s
    np.testing.assert_allclose(state.v.numpy()[:, 0], scale * 1.0, atol=1e-5)
    np.testing.assert_allclose(state.kinematic_velocity.numpy()[:, 0], 1.0, atol=1e-5)


def _translating_bar(scale_top: float, frames: int, damping: float = 0.0):
    """A 0.3 m bar driven along +x at 0.5 m/s; its top third gets ``scale_top`` of the drive."""
    from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions

    s = 0.02
    idx = np.stack(np.meshgrid(np.arange(5), np.arange(15), np.arange(5), indexing="ij"), -1).reshape(-1, 3)
    x = (np.array([-0.05, 0.1, -0.05]) + (idx + 0.5) * s).astype(np.float32)
    n = len(x)
    ps = ParticleSet(x, np.zeros((n, 3), np.float32), np.full(n, s**3, np.float32), np.full(n, 1000.0, np.float32),
                     np.full(n, 2.0e4, np.float32), np.full(n, 0.3, np.float32), np.zeros(n, np.float32),
                     np.zeros(n, np.int32))
    frame_dt = 0.02
    targets = np.tile(np.eye(4, dtype=np.float32), (frames + 1, 1, 1, 1))
    targets[:, 0, 0, 3] = 0.5 * frame_dt * np.arange(frames + 1)
    top = x[:, 1] > 0.3
    scale = np.where(top, scale_top, 1.0).astype(np.float32)
    rig = KinematicRig(np.arange(n, dtype=np.int32), x.copy(), np.zeros((n, 1), np.int32), np.ones((n, 1), np.float32),
                       np.array([-1], np.int32), np.flatnonzero(~top).astype(np.int32), np.zeros(int((~top).sum()), np.int32),
                       targets, kinematic_scale=scale)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.6, 0.6, 0.3], 0.04)
    solver = MPMSolver(ps, grid, SolverOptions(method="decoupled", frame_dt=frame_dt, substeps=20, gravity=(0.0, 0.0, 0.0),
                                               response_damping=damping), [rig], device="cpu")
    lag = []
    for f in range(1, frames + 1):
        solver.advance_frame()
        lag.append(float(targets[f, 0, 0, 3] - solver.positions()[top, 0].mean() + x[top, 0].mean()))
    return np.array(lag)


def test_an_undriven_region_follows_its_neighbours_by_stress():
    """The top third gets no drive at all (attenuation 1). The kinematic grid keeps its commanded
    motion, so its lag is elastic strain and the stress pulls it along. The drive is an impulse per
    frame, not a constraint: without response damping the driven part shares its momentum with the
    lagging one and the whole bar falls behind; with it the driven part is brought back to the
    commanded motion each frame and the undriven top settles at a bounded lag."""
    travelled = 0.5 * 0.02 * 30
    free = _translating_bar(0.0, 30)
    damped = _translating_bar(0.0, 30, damping=0.2)
    assert free[-1] > 0.5 * travelled  # momentum shared: the bar lags more and more
    assert 0.005 < damped[-1] < 0.06  # carried by stress, a few centimetres behind
    assert damped[-1] - damped[-6] < 0.002  # and no longer falling behind
    assert np.abs(_translating_bar(1.0, 30)).max() < 1e-3  # a fully driven bar follows exactly


def test_response_damping_removes_a_fraction_of_the_physical_response_per_frame():
    import warp as wp

    from sim import KinematicDriver, KinematicRig

    canonical = np.zeros((3, 3), np.float32)
    targets = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1, 1))  # the target stands still
    rig = KinematicRig(np.arange(3, dtype=np.int32), canonical, np.zeros((3, 1), np.int32), np.ones((3, 1), np.float32),
                       np.array([-1], np.int32), np.arange(3, dtype=np.int32), np.zeros(3, np.int32), targets)
    for damping in (0.0, 0.25):
        driver = KinematicDriver([rig], 0.02, 0.0, wp.get_device("cpu"), response_damping=damping)
        state = type("S", (), {})()
        state.x = wp.array(canonical, dtype=wp.vec3, device="cpu")
        state.v = wp.array(np.float32([[1.0, 0, 0], [0, 2.0, 0], [0, 0, -4.0]]), dtype=wp.vec3, device="cpu")
        state.kinematic_velocity = wp.zeros(3, dtype=wp.vec3, device="cpu")
        driver.update(0, state)
        np.testing.assert_allclose(state.v.numpy(), (1.0 - damping) * np.float32([[1.0, 0, 0], [0, 2.0, 0], [0, 0, -4.0]]),
                                   atol=1e-6)
    with pytest.raises(ValueError, match=r"response_damping must lie in \[0, 1\), got 1.0"):
        KinematicDriver([rig], 0.02, 0.0, wp.get_device("cpu"), response_damping=1.0)


def test_response_damping_per_rig_damps_each_avatar_by_its_own_fraction():
    import warp as wp

    from sim import KinematicDriver, KinematicRig

    canonical = np.zeros((3, 3), np.float32)
    targets = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1, 1))

    def rig(first: int) -> KinematicRig:
        return KinematicRig(np.arange(first, first + 3, dtype=np.int32), canonical, np.zeros((3, 1), np.int32),
                            np.ones((3, 1), np.float32), np.array([-1], np.int32), np.arange(3, dtype=np.int32),
                            np.zeros(3, np.int32), targets)

    driver = KinematicDriver([rig(0), rig(3)], 0.02, 0.0, wp.get_device("cpu"), response_damping=[0.0, 0.25])
    assert driver.servo_gains == [(0.0, 0.0), (0.0, 0.25)]
    state = type("S", (), {})()
    state.x = wp.zeros(6, dtype=wp.vec3, device="cpu")
    state.v = wp.array(np.ones((6, 3), np.float32), dtype=wp.vec3, device="cpu")
    state.kinematic_velocity = wp.zeros(6, dtype=wp.vec3, device="cpu")
    driver.update(0, state)
    np.testing.assert_allclose(state.v.numpy()[:, 0], [1, 1, 1, 0.75, 0.75, 0.75], atol=1e-6)
    with pytest.raises(ValueError, match=r"pose_tracking_gain must be a number or one per rig \(2\), got 3 values"):
        KinematicDriver([rig(0), rig(3)], 0.02, 0.0, wp.get_device("cpu"), pose_tracking_gain=[0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"response_damping must lie in \[0, 1\), got \[0.0, 1.0\]"):
        KinematicDriver([rig(0), rig(3)], 0.02, 0.0, wp.get_device("cpu"), response_damping=[0.0, 1.0])


def test_garments_come_from_the_outfit_and_reach_the_particles_under_them():
    from gaussians.avatars.anny import cached_anny_avatar
    from gaussians.avatars.regions import GARMENT_REGIONS, garment_labels

    av = cached_anny_avatar()
    names = av.garment_names
    counts = {n: int(np.sum(av.garments == names.index(n))) for n in GARMENT_REGIONS}
    assert all(c > 100 for c in counts.values()), counts
    y = av.cloud.means[:, 1]
    assert np.median(y[av.garments == names.index("shoes")]) < 0.1  # on the feet
    assert np.median(y[av.garments == names.index("hair")]) > 1.45  # on the head
    shirt_y = np.median(y[av.garments == names.index("shirt")])
    shorts_y = np.median(y[av.garments == names.index("shorts")])
    assert shirt_y > shorts_y + 0.3
    cfg = load_config(overrides=["avatar.num_gaussians=15000", "sim.dx_m=0.05", "sim.frames=2", "eval.frames=[2]",
                                 "material.regions={torso: {youngs_modulus_pa: 3.0e4}, shirt: {youngs_modulus_pa: 5.0e3, "
                                 "density_kgpm3: 300.0}}"])
    scene = prepare_scene(cfg)
    p = scene.particles
    n = len(scene.rigs[0].driven_particles)
    shirt = np.isclose(p.youngs_modulus[:n], 5.0e3)
    assert np.all(np.isclose(p.densities[:n][shirt], 300.0))
    assert shirt[: len(av.cloud)].sum() == counts["shirt"]  # every shirt Gaussian (same sampling, seed 0)
    interior_shirt = shirt[len(av.cloud):].sum()
    assert 0 < interior_shirt < shirt[: len(av.cloud)].sum()  # a layer under it, not the whole chest
    assert np.any(np.isclose(p.youngs_modulus[:n], 3.0e4))  # the torso under the shirt keeps the torso's entry
    # an interior particle deep inside is in no garment
    deep = garment_labels(np.float32([[0.0, 1.2, 0.0]]), av.cloud.means, av.garments, names, 0.02, 0)
    assert deep[0] == -1
