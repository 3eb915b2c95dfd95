"""Physics tests of the MPM solver and its kinematic driver (CPU, small scenes)."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import lattice_block, rotation_y, spinning_block_solver

from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SimulationError, SolverOptions, kabsch_numpy, lbs_numpy


def block(lower, size, spacing, density=1000.0, E=1e4, nu=0.3, gravity=1.0, field=-1) -> ParticleSet:
    return lattice_block(lower, size, spacing, density=density, E=E, nu=nu, gravity=gravity, field=field)


def test_free_fall_follows_half_g_t_squared():
    ps = block([0.0, 1.0, 0.0], [0.2, 0.2, 0.2], 0.025)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.5, 1.4, 0.5], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=10), device="cpu")
    y0 = solver.positions()[:, 1].mean()
    for _ in range(30):
        solver.advance_frame()
    drop = y0 - solver.positions()[:, 1].mean()
    expected = 0.5 * 9.81 * 0.3**2
    assert abs(drop - expected) / expected < 0.01
    assert solver.positions()[:, 1].min() > 0.2  # still in the air


def test_stiff_block_rests_on_ground():
    ps = block([-0.1, 0.0, -0.1], [0.2, 0.2, 0.2], 0.025, E=2e5, nu=0.3)
    grid = GridSpec.from_bounds([-0.4, 0.0, -0.4], [0.4, 0.5, 0.4], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=1 / 30, substeps=None, ground_friction=0.5), device="cpu")
    com0 = solver.positions().mean(0)
    for _ in range(30):
        solver.advance_frame()
    x = solver.positions()
    assert np.linalg.norm(x.mean(0) - com0) < 0.002
    assert x[:, 1].min() >= 0.0
    assert solver.escaped_count == 0


def test_kabsch_recovers_random_rigid_transforms_and_reflections():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(40, 3))
    for _ in range(5):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        t = rng.normal(size=3)
        R_est, t_est = kabsch_numpy(a, a @ R.T + t)
        angle = np.arccos(np.clip((np.trace(R_est.T @ R) - 1) / 2, -1, 1))
        assert angle < 1e-4 and np.allclose(t_est, t, atol=1e-6)
    # a reflected target: the result is still a proper rotation
    R_est, _ = kabsch_numpy(a, a * np.array([-1.0, 1.0, 1.0]))
    assert np.isclose(np.linalg.det(R_est), 1.0)


def test_lbs_identity_returns_rest_positions():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    idx = rng.integers(0, 5, size=(50, 4)).astype(np.int32)
    w = rng.random((50, 4)).astype(np.float32)
    w /= w.sum(1, keepdims=True)
    out = lbs_numpy(pts, idx, w, np.tile(np.eye(4), (5, 1, 1)))
    assert np.allclose(out, pts, atol=1e-6)


@pytest.mark.parametrize("method", ["decoupled", "basic"])
def test_kinematic_rigid_rotation(method):
    solver = spinning_block_solver(method)
    for _ in range(10):
        solver.advance_frame()
    F = solver.deformation_gradients()
    deviation = np.abs(F - np.eye(3)).max()
    x = solver.positions()
    x_cano = solver.driver.canonical.numpy()
    target = lbs_numpy(x_cano, np.zeros((len(x), 1), np.int32), np.ones((len(x), 1), np.float32),
                       solver.driver.targets_host[10])
    err = np.linalg.norm(x - target, axis=1).mean()
    if method == "decoupled":
        assert deviation < 1e-3
        assert err < 0.005
    else:
        assert deviation > 0.1  # the commanded rotation went into F and became stress


def test_nonfinite_state_raises_with_frame_and_particle():
    ps = block([0.0, 0.5, 0.0], [0.1, 0.1, 0.1], 0.025)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.4, 0.8, 0.4], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=2), device="cpu")
    v = solver.velocities()
    v[7] = np.nan
    solver.state.v.assign(v)
    with pytest.raises(SimulationError, match=r"frame 0: particle \d+"):
        solver.advance_frame()


def test_particles_outside_the_grid_are_rejected():
    ps = block([0.0, 0.5, 0.0], [0.1, 0.1, 0.1], 0.025)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.05, 0.8, 0.4], 0.05)
    with pytest.raises(ValueError, match="outside the grid"):
        MPMSolver(ps, grid, SolverOptions(), device="cpu")


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q * np.linalg.det(q)


def test_device_kabsch_matches_random_rigid_transforms_for_all_bones_at_once():
    import warp as wp

    from sim import KinematicDriver

    rng = np.random.default_rng(3)
    joints, per_bone = 6, 25
    canonical = rng.normal(scale=0.05, size=(joints * per_bone, 3)).astype(np.float32)
    bone_joints = np.repeat(np.arange(joints), per_bone).astype(np.int32)
    truth = [(random_rotation(rng), rng.normal(size=3)) for _ in range(joints)]
    current = np.stack([truth[j][0] @ canonical[i] + truth[j][1] for i, j in enumerate(bone_joints)])
    # joint 5: a mirrored point set; the answer must still be a proper rotation (the reference's)
    mirrored = canonical[bone_joints == 5] * np.array([-1.0, 1.0, 1.0])
    current[bone_joints == 5] = mirrored
    n = len(canonical)
    rig = KinematicRig(np.arange(n, dtype=np.int32), canonical, np.zeros((n, 1), np.int32) + bone_joints[:, None],
                       np.ones((n, 1), np.float32), np.array([-1, 0, 0, 1, 2, 3], np.int32),
                       np.arange(n, dtype=np.int32), bone_joints, np.tile(np.eye(4, dtype=np.float32), (2, joints, 1, 1)))
    driver = KinematicDriver([rig], 0.02, 0.0, wp.get_device("cpu"), max_bone_deviation_deg=0.0)
    driver.estimate_bones(wp.array(current.astype(np.float32), dtype=wp.vec3, device="cpu"))
    estimated = driver.estimated.numpy().reshape(joints, 4, 4)
    for j in range(5):
        R, t = truth[j]
        M = estimated[j, :3, :3].astype(np.float64).T @ R
        angle = np.arcsin(min(1.0, np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]) / 2))
        assert angle < 1e-4 and np.trace(M) > 2.9, (j, angle)
        np.testing.assert_allclose(estimated[j, :3, 3], t, atol=1e-5)
    R_ref, t_ref = kabsch_numpy(canonical[bone_joints == 5], mirrored)
    assert np.isclose(np.linalg.det(estimated[5, :3, :3]), 1.0, atol=1e-5)
    np.testing.assert_allclose(estimated[5, :3, :3], R_ref, atol=1e-4)


def test_particles_thrown_at_a_wall_stop_inside_the_grid_and_are_counted():
    ps = block([0.0, 0.5, 0.0], [0.1, 0.1, 0.1], 0.025, gravity=0.0)
    ps.velocities[:] = (30.0, 0.0, 0.0)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.4, 0.8, 0.4], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=10), device="cpu")
    for _ in range(5):
        solver.advance_frame()
    x = solver.positions()
    assert solver.escaped_count > 0
    assert np.all(x <= grid.upper + 1e-6) and np.all(x >= grid.lower - 1e-6)


def test_resting_on_the_ground_is_not_an_escape():
    ps = block([-0.1, 0.0, -0.1], [0.2, 0.1, 0.2], 0.025)
    grid = GridSpec.from_bounds([-0.4, 0.0, -0.4], [0.4, 0.5, 0.4], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=10), device="cpu")
    for _ in range(10):
        solver.advance_frame()
    assert solver.escaped_count == 0 and solver.positions()[:, 1].min() >= 0.0


def colliding_blocks(multi_field: bool, frames: int = 30):
    """Two equal elastic blocks meet head-on (no gravity); returns the solver and each block's slice."""
    a = block([-0.17, 0.4, -0.05], [0.1, 0.1, 0.1], 0.0125, E=2e4, gravity=0.0)
    b = block([0.07, 0.4, -0.05], [0.1, 0.1, 0.1], 0.0125, E=2e4, gravity=0.0)
    a.velocities[:] = (1.5, 0.0, 0.0)
    b.velocities[:] = (-0.5, 0.0, 0.0)
    if multi_field:
        b.contact_field[:] = 1
    ps = ParticleSet.concatenate([a, b])
    grid = GridSpec.from_bounds([-0.6, 0.0, -0.3], [0.6, 0.8, 0.3], 0.025)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=None, gravity=(0.0, 0.0, 0.0)), device="cpu")
    velocities = []
    for _ in range(frames):
        solver.advance_frame()
        v = solver.velocities()
        velocities.append((v[: len(a)].mean(0)[0], v[len(a):].mean(0)[0]))
    return solver, len(a), np.array(velocities)


def test_multi_field_contact_conserves_momentum_and_lets_bodies_separate():
    solver, n, vel = colliding_blocks(multi_field=True)
    momentum = vel.sum(1)  # equal masses: total momentum / m
    assert np.all(np.abs(momentum - 1.0) < 0.01), momentum
    assert vel[-1, 0] < vel[-1, 1] - 0.5  # after the collision they move apart
    x = solver.positions()
    assert x[:n, 0].max() < x[n:, 0].min()  # and never interpenetrated


def test_contact_impulse_is_each_bodys_momentum_change_equal_and_opposite():
    """``take_contact_impulses``: what each block received through multi-field contact, summed in the grid
    update, is its own momentum change read from the particles (no gravity, ground or walls reach them),
    and the two are equal and opposite; the shared grid resolves no exchange, so it reads zero."""
    for multi_field in (True, False):
        solver, n, _ = colliding_blocks(multi_field, frames=0)
        m = solver.model.mass.numpy().astype(np.float64)
        p0 = [(m[s, None] * solver.velocities()[s]).sum(0) for s in (slice(0, n), slice(n, None))]
        taken = np.zeros((2, 3))
        for _ in range(30):
            solver.advance_frame()
            j = solver.take_contact_impulses()
            taken[: len(j)] += j
        p1 = [(m[s, None] * solver.velocities()[s]).sum(0) for s in (slice(0, n), slice(n, None))]
        if not multi_field:
            assert np.all(taken == 0.0)
            continue
        dp = np.array(p1) - np.array(p0)
        assert abs(taken[0, 0]) > 0.1 * abs(p0[0][0]), taken  # a real exchange
        np.testing.assert_allclose(taken, dp, atol=0.01 * abs(taken[0, 0]))
        assert np.linalg.norm(taken[0] + taken[1]) < 1e-4 * np.linalg.norm(taken[0])


def pulled_apart(multi_field: bool) -> float:
    """Block B leaves block A, which it touches, at 1 m/s; returns A's mean speed afterwards."""
    a = block([-0.1, 0.4, -0.05], [0.1, 0.1, 0.1], 0.0125, E=2e4, gravity=0.0)
    b = block([0.0, 0.4, -0.05], [0.1, 0.1, 0.1], 0.0125, E=2e4, gravity=0.0)
    b.velocities[:] = (1.0, 0.0, 0.0)
    if multi_field:
        b.contact_field[:] = 1
    ps = ParticleSet.concatenate([a, b])
    grid = GridSpec.from_bounds([-0.4, 0.0, -0.3], [0.6, 0.8, 0.3], 0.025)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=None, gravity=(0.0, 0.0, 0.0)), device="cpu")
    for _ in range(10):
        solver.advance_frame()
    return float(np.linalg.norm(solver.velocities()[: len(a)].mean(0)))


def test_shared_grid_is_sticky_and_multi_field_contact_has_no_tension():
    assert pulled_apart(multi_field=False) > 0.1  # the shared grid drags the resting block along
    assert pulled_apart(multi_field=True) < 0.01


def test_recovered_bone_rotation_is_clamped_to_the_commanded_one():
    import warp as wp

    from sim import KinematicDriver

    rng = np.random.default_rng(4)
    canonical = rng.normal(scale=0.05, size=(30, 3)).astype(np.float32)
    n = len(canonical)
    rig = KinematicRig(np.arange(n, dtype=np.int32), canonical, np.zeros((n, 1), np.int32), np.ones((n, 1), np.float32),
                       np.array([-1], np.int32), np.arange(n, dtype=np.int32), np.zeros(n, np.int32),
                       np.tile(np.eye(4, dtype=np.float32), (2, 1, 1, 1)))
    driver = KinematicDriver([rig], 0.02, 0.0, wp.get_device("cpu"), max_bone_deviation_deg=10.0)
    R = rotation_y(np.radians(60.0))  # the bone particles say 60 degrees; the command was 0
    driver.estimate_bones(wp.array((canonical @ R.T).astype(np.float32), dtype=wp.vec3, device="cpu"))
    est = driver.estimated.numpy().reshape(4, 4)
    angle = np.degrees(np.arccos(np.clip((np.trace(est[:3, :3]) - 1) / 2, -1, 1)))
    assert abs(angle - 10.0) < 0.05
    axis = np.array([est[0, 2] - est[2, 0], 0.0, 0.0])
    assert axis[0] > 0  # about +y, the same way as the particles turned
    np.testing.assert_allclose(est[:3, :3] @ canonical.mean(0) + est[:3, 3], (canonical @ R.T).mean(0), atol=1e-6)


def test_recovered_child_joint_stays_attached_to_its_parent():
    import warp as wp

    from sim import KinematicDriver

    rng = np.random.default_rng(5)
    parent_pts = rng.normal(scale=0.03, size=(20, 3)) + [0.0, 0.0, 0.0]
    child_pts = rng.normal(scale=0.03, size=(20, 3)) + [0.0, -0.3, 0.0]
    canonical = np.concatenate([parent_pts, child_pts]).astype(np.float32)
    joints = np.repeat([0, 1], 20).astype(np.int32)
    n = len(canonical)
    heads = np.array([[0.0, 0.1, 0.0], [0.0, -0.15, 0.0]], np.float32)
    rig = KinematicRig(np.arange(n, dtype=np.int32), canonical, joints[:, None], np.ones((n, 1), np.float32),
                       np.array([-1, 0], np.int32), np.arange(n, dtype=np.int32), joints,
                       np.tile(np.eye(4, dtype=np.float32), (2, 2, 1, 1)), heads=heads)
    driver = KinematicDriver([rig], 0.02, 0.0, wp.get_device("cpu"), max_bone_deviation_deg=0.0)
    R = rotation_y(np.radians(20.0))
    moved = canonical.copy()
    moved[20:] = (child_pts - heads[1]) @ R.T + heads[1] + [0.25, 0.0, 0.0]  # rotated and torn 25 cm away
    state = type("S", (), {})()
    state.x = wp.array(moved, dtype=wp.vec3, device="cpu")
    state.v = wp.zeros(n, dtype=wp.vec3, device="cpu")
    state.kinematic_velocity = wp.zeros(n, dtype=wp.vec3, device="cpu")
    driver.update(0, state)
    current = driver.current.numpy().reshape(2, 4, 4)
    np.testing.assert_allclose(current[1, :3, :3], R, atol=1e-4)  # the rotation is recovered
    pivot = current[1, :3, :3] @ heads[1] + current[1, :3, 3]
    np.testing.assert_allclose(pivot, heads[1], atol=1e-5)  # but the joint stays on its parent


@pytest.mark.parametrize("gain, expected_deg", [(0.0, 30.0), (0.5, 15.0), (1.0, 0.0)])
def test_pose_tracking_gain_drives_the_bone_back_to_the_target(gain, expected_deg):
    import warp as wp

    from sim import KinematicDriver

    rng = np.random.default_rng(6)
    canonical = rng.normal(scale=0.05, size=(30, 3)).astype(np.float32)
    n = len(canonical)
    rig = KinematicRig(np.arange(n, dtype=np.int32), canonical, np.zeros((n, 1), np.int32), np.ones((n, 1), np.float32),
                       np.array([-1], np.int32), np.arange(n, dtype=np.int32), np.zeros(n, np.int32),
                       np.tile(np.eye(4, dtype=np.float32), (2, 1, 1, 1)), heads=np.zeros((1, 3), np.float32))
    driver = KinematicDriver([rig], 0.02, 0.0, wp.get_device("cpu"), max_bone_deviation_deg=0.0, pose_tracking_gain=gain)
    state = type("S", (), {})()
    state.x = wp.array((canonical @ rotation_y(np.radians(30.0)).T).astype(np.float32), dtype=wp.vec3, device="cpu")
    state.v = wp.zeros(n, dtype=wp.vec3, device="cpu")
    state.kinematic_velocity = wp.zeros(n, dtype=wp.vec3, device="cpu")
    driver.update(0, state)

    def angle_deg(T):
        R = T.reshape(4, 4)[:3, :3]
        return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))

    # the recovered bone is where the particles are; the frame drives them toward the pulled-back pose
    assert abs(angle_deg(driver.current.numpy()) - 30.0) < 0.05
    assert abs(angle_deg(driver.following.numpy()) - expected_deg) < 0.05
    R_next = driver.following.numpy().reshape(4, 4)[:3, :3]
    x_next = state.x.numpy() + 0.02 * state.kinematic_velocity.numpy()
    np.testing.assert_allclose(x_next, canonical @ R_next.T, atol=2e-5)


@pytest.mark.parametrize("name", ["fixed_corotated", "neo_hookean", "linear_corotated"])
def test_stress_is_symmetric_finite_and_zero_at_rest_even_for_inverted_F(name):
    import sim_kernels as K
    import warp as wp

    from sim.materials import MATERIALS

    rng = np.random.default_rng(7)
    F = np.eye(3) + 0.3 * rng.normal(size=(64, 3, 3))
    F[:16, :, 0] *= -1  # det F < 0
    F[16] = np.eye(3)
    F[17] = np.diag([1.0, 1.0, 0.0])  # collapsed
    F_wp = wp.array(F.astype(np.float32), dtype=wp.mat33, device="cpu")
    out = wp.zeros(64, dtype=wp.mat33, device="cpu")
    wp.launch(K.evaluate_stress, 64, inputs=[F_wp, 3e4, 5e4, MATERIALS[name], out], device="cpu")
    tau = out.numpy()
    assert np.all(np.isfinite(tau))
    np.testing.assert_allclose(tau, tau.transpose(0, 2, 1), atol=1e-2)
    np.testing.assert_allclose(tau[16], 0.0, atol=0.3)  # float32 SVD: ~1e-6 of mu


def sag(E: float, model: str = "fixed_corotated") -> float:
    """Steady sag [m] of the top of a 0.2 m block resting on the ground under gravity."""
    from sim.materials import material_codes

    ps = block([-0.1, 0.0, -0.1], [0.2, 0.2, 0.2], 0.025, E=E, nu=0.3)
    ps.material = material_codes(model, len(ps))
    grid = GridSpec.from_bounds([-0.4, 0.0, -0.4], [0.4, 0.4, 0.4], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.02, ground_sticky=True), device="cpu")
    top0 = solver.positions()[:, 1].max()
    tops = []
    for f in range(40):
        solver.advance_frame()
        if f >= 25:
            tops.append(solver.positions()[:, 1].max())
    return float(top0 - np.mean(tops))


def test_soft_and_stiff_blocks_deform_in_the_ratio_of_their_moduli():
    soft, stiff = sag(1e4), sag(4e4)
    assert soft > 0 and stiff > 0
    assert abs(soft / stiff / 4.0 - 1.0) < 0.15, (soft, stiff)


def test_material_models_agree_at_small_strain():
    ref = sag(4e4)
    for model in ("neo_hookean", "linear_corotated"):
        assert abs(sag(4e4, model) / ref - 1.0) < 0.1, model


def angular_momentum_after(transfer: str, substeps: int = 100) -> tuple[float, float]:
    ps = block([-0.1, 0.3, -0.1], [0.2, 0.2, 0.2], 0.0125, E=1e4, gravity=0.0)
    center = ps.positions.mean(0)
    r = ps.positions - center
    omega = np.array([0.0, 3.0, 0.0])
    ps.velocities[:] = np.cross(omega, r)
    grid = GridSpec.from_bounds([-0.4, 0.0, -0.4], [0.4, 0.7, 0.4], 0.025)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=2e-4, substeps=1, transfer=transfer,
                                               gravity=(0.0, 0.0, 0.0)), device="cpu")
    m = ps.masses[:, None]

    def L():
        x, v = solver.positions(), solver.velocities()
        return np.sum(np.cross(x - (x * m).sum(0) / m.sum(), v * m), axis=0)[1]

    solver.advance_frame()  # the first transfer starts from C = 0 (PIC-like) in both modes
    L0 = L()
    for _ in range(substeps):
        solver.advance_frame()
    return L0, L()


def test_apic_keeps_angular_momentum_and_pic_loses_it():
    L0, L1 = angular_momentum_after("apic")
    assert abs(L1 / L0 - 1.0) < 0.02, (L0, L1)
    P0, P1 = angular_momentum_after("pic")
    assert P1 / P0 < 0.9, (P0, P1)


def test_no_stress_method_removes_the_avatars_elastic_stress():
    assert spinning_block_solver("basic").wave_speed > 0
    s = spinning_block_solver("no_stress")
    assert s.wave_speed == 0.0 and s.num_fields == 0  # no avatar stress, no kinematic grid
    for _ in range(3):
        s.advance_frame()
    assert np.all(np.isfinite(s.positions()))


def push_ball(ball_mass_kg: float) -> tuple[float, float]:
    """A kinematically driven 8 kg block moving at 1.5 m/s hits a ball at rest (no gravity).

    Returns the ball's final speed [m/s] and the block's mean distance from its commanded path [m].
    """
    pusher = block([-0.3, 0.3, -0.1], [0.2, 0.2, 0.2], 0.025, E=1e5, gravity=0.0, field=0)
    radius, spacing = 0.08, 0.02
    g = np.stack(np.meshgrid(*[np.arange(-radius, radius + 1e-9, spacing)] * 3, indexing="ij"), -1).reshape(-1, 3)
    g = g[np.linalg.norm(g, axis=1) <= radius]
    k = len(g)
    volume = np.full(k, (4.0 / 3.0) * np.pi * radius**3 / k, np.float32)
    ball = ParticleSet((g + [0.0, 0.4, 0.0]).astype(np.float32), np.zeros((k, 3), np.float32), volume,
                       np.full(k, ball_mass_kg / volume.sum(), np.float32), np.full(k, 2e4, np.float32),
                       np.full(k, 0.3, np.float32), np.zeros(k, np.float32), np.full(k, -1, np.int32))
    ps = ParticleSet.concatenate([pusher, ball])
    n = len(pusher)
    frames, frame_dt, speed = 20, 0.01, 1.5
    targets = np.tile(np.eye(4, dtype=np.float32), (frames + 1, 1, 1, 1))
    targets[:, 0, 0, 3] = speed * frame_dt * np.arange(frames + 1)
    rig = KinematicRig(np.arange(n, dtype=np.int32), pusher.positions.copy(), np.zeros((n, 1), np.int32),
                       np.ones((n, 1), np.float32), np.array([-1], np.int32), np.arange(n, dtype=np.int32),
                       np.zeros(n, np.int32), targets)
    grid = GridSpec.from_bounds([-0.5, 0.0, -0.4], [1.0, 0.8, 0.4], 0.025)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=frame_dt, gravity=(0.0, 0.0, 0.0)), [rig], device="cpu")
    for _ in range(frames):
        solver.advance_frame()
    x, v = solver.positions(), solver.velocities()
    m = ps.masses[n:, None]
    ball_speed = float(np.linalg.norm((v[n:] * m).sum(0) / m.sum()))
    deviation = float(np.linalg.norm(x[:n] - (pusher.positions + targets[-1, 0, :3, 3]), axis=1).mean())
    return ball_speed, deviation


def test_heavier_ball_leaves_slower_and_deflects_the_avatar_more():
    light_speed, light_dev = push_ball(0.5)
    heavy_speed, heavy_dev = push_ball(8.0)
    assert light_speed > 0.5 and heavy_speed > 0.1  # both balls were hit
    assert heavy_speed < light_speed
    assert heavy_dev > light_dev


def test_elastic_bar_vibrates_at_the_wave_speed_sqrt_E_over_rho():
    """Free-free bar, first mode: v(x, t) = v0 cos(pi x / L) cos(pi c t / L); with nu = 0, c = sqrt(E / rho)."""
    E, rho, L = 1e4, 1000.0, 0.6
    bar = block([0.0, 0.3, -0.05], [L, 0.1, 0.1], 0.0125, density=rho, E=E, nu=0.0, gravity=0.0)
    shape = np.cos(np.pi * bar.positions[:, 0] / L)
    bar.velocities[:, 0] = 0.05 * shape
    grid = GridSpec.from_bounds([-0.2, 0.0, -0.3], [L + 0.2, 0.6, 0.3], 0.025)
    solver = MPMSolver(bar, grid, SolverOptions(frame_dt=0.002, gravity=(0.0, 0.0, 0.0)), device="cpu")
    times, amplitude = [0.0], [1.0]
    while times[-1] < 0.2:
        solver.advance_frame()
        times.append(times[-1] + 0.002)
        amplitude.append(float(solver.velocities()[:, 0] @ shape / (0.05 * shape @ shape)))
    a = np.array(amplitude)
    i = int(np.argmax(a < 0))  # first zero crossing: a quarter period
    t_quarter = times[i - 1] + (times[i] - times[i - 1]) * a[i - 1] / (a[i - 1] - a[i])
    c_measured = 2 * L / (4 * t_quarter)  # period T = 2 L / c = 4 t_quarter
    print(f"bar wave speed {c_measured:.3f} m/s vs sqrt(E/rho) = {np.sqrt(E / rho):.3f} m/s")
    assert abs(c_measured / np.sqrt(E / rho) - 1.0) < 0.10, c_measured


@pytest.mark.parametrize("slope_deg, slides", [(20.0, False), (35.0, True)])
def test_block_on_a_slope_stays_below_the_friction_angle_and_slides_above(slope_deg, slides):
    """A slope of angle theta as tilted gravity over the ground plane, Coulomb mu = 0.5 (tan 26.6 deg)."""
    mu, theta = 0.5, np.radians(slope_deg)
    ps = block([-0.05, 0.0, -0.05], [0.1, 0.1, 0.1], 0.0125, E=2e5, nu=0.3)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.2], [0.6, 0.3, 0.2], 0.025)
    g = 9.81 * np.array([np.sin(theta), -np.cos(theta), 0.0])
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, gravity=tuple(g), ground_friction=mu), device="cpu")
    x0 = solver.positions()[:, 0].mean()
    for _ in range(30):
        solver.advance_frame()
    moved = solver.positions()[:, 0].mean() - x0
    expected = 0.5 * 9.81 * (np.sin(theta) - mu * np.cos(theta)) * 0.3**2
    if slides:
        assert abs(moved / expected - 1.0) < 0.3, (moved, expected)
    else:
        assert abs(moved) < 0.005, moved


def _landing_block(ground_on_response: bool, frames: int = 12):
    """A driven block that comes down at 2 m/s and stops with its base exactly on the ground at
    frame 5, then stands still (the kinematic target never goes below the ground)."""
    ps = block([-0.05, 0.21, -0.05], [0.1, 0.1, 0.1], 0.02, E=1e5, gravity=0.0, field=0)
    n = len(ps)
    frame_dt = 0.02
    drop = np.minimum(np.arange(frames + 1), 5) * (2.0 * frame_dt)  # 0.2 m over 5 frames
    targets = np.tile(np.eye(4, dtype=np.float32), (frames + 1, 1, 1, 1))
    targets[:, 0, 1, 3] = -drop
    rig = KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), np.zeros((n, 1), np.int32),
                       np.ones((n, 1), np.float32), np.array([-1], np.int32), np.arange(n, dtype=np.int32),
                       np.zeros(n, np.int32), targets)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.3, 0.5, 0.3], 0.025)
    opts = SolverOptions(method="decoupled", frame_dt=frame_dt, substeps=20, gravity=(0.0, 0.0, 0.0), ground_y=0.0,
                         ground_on_response=ground_on_response)
    solver = MPMSolver(ps, grid, opts, [rig], device="cpu")
    errors = []
    for f in range(1, frames + 1):
        solver.advance_frame()
        target = ps.positions + np.float32([0.0, -drop[f], 0.0])
        errors.append(float(np.linalg.norm(solver.positions() - target, axis=1).mean()))
    return np.array(errors), solver.positions()


def test_a_driven_body_landing_as_commanded_is_not_stopped_early_by_the_ground():
    """The block lands (lowest particle centres at y = 0.02) exactly when commanded. With the
    ground acting on the physical response only, it tracks the landing; with the plain velocity
    meeting the ground nodes under it, it is stopped early and keeps an error afterwards."""
    on_response, x = _landing_block(True)
    plain, _ = _landing_block(False)
    assert on_response.max() < 1e-3
    assert plain[-1] > 5 * max(on_response[-1], 1e-4)
    assert x[:, 1].min() >= 0.0  # and nothing goes below the ground


def test_cell_order_follows_the_grid_within_each_body():
    from sim import cell_order

    grid = GridSpec.from_bounds([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 0.05)
    rng = np.random.default_rng(0)
    x = rng.random((20000, 3))
    body = rng.integers(0, 3, len(x))
    body.sort()  # bodies are blocks of rows, as a scene stores them
    order = cell_order(x, grid, body)
    assert np.array_equal(np.sort(order), np.arange(len(x)))
    np.testing.assert_array_equal(body[order], body)  # every body keeps its block of rows

    def neighbours(rows):  # consecutive particles in the same or an adjacent cell
        cell = np.floor((x[rows] - np.asarray(grid.origin)) / grid.dx).astype(int)
        return float(np.mean(np.all(np.abs(np.diff(cell, axis=0)) <= 1, axis=1)))

    assert neighbours(np.arange(len(x))) < 0.01 and neighbours(order) > 0.8
    same = np.floor((x - np.asarray(grid.origin)) / grid.dx).astype(int)
    key = [tuple(c) + (b,) for c, b in zip(same[order], body[order])]
    firsts = {}
    for i, k in enumerate(key):  # one cell's particles are one run of rows, in their old order
        firsts.setdefault(k, []).append(order[i])
    assert all(np.all(np.diff(v) > 0) for v in firsts.values())
    assert len({k for i, k in enumerate(key) if i == 0 or key[i - 1] != k}) == len(firsts)
