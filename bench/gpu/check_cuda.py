"""Run the new solver tests' scenarios on CUDA (graph capture on), plus graph-vs-no-graph and timing.

``PIAVATAR_TEST_DEVICE`` (default cuda:0) names the device (cpu: ``GPU_DRY=1`` in bench/gpu/lib.sh)."""
import os
import sys
import time
import traceback

sys.path[:0] = ["tests", "tests/sim"]
import numpy as np
import warp as wp

DEVICE = os.environ.get("PIAVATAR_TEST_DEVICE", "cuda:0")

wp.config.log_level = wp.LOG_WARNING
import sim.solver as SOL

orig_init = SOL.MPMSolver.__init__
def cuda_init(self, *a, device=None, **k):
    orig_init(self, *a, device=DEVICE, **k)
SOL.MPMSolver.__init__ = cuda_init

import test_conservation as C
import test_health_errors as E
import test_kinematic_interpolation as I
import test_plasticity as P
import test_settle as ST
import test_skip_idle as SI
import test_solver as T
import test_stress_norm as SN

try:
    import test_active_region as A
except Exception as e:  # keep the other checks running
    A = None
    print("cannot import test_active_region:", e)
runs = ([("active region on CUDA", A.test_cuda_active_region_matches_the_whole_grid_and_the_stencil_box)] if A else []) + [
    ("plastic stretched", lambda: P.test_block_loaded_beyond_yield_keeps_the_strain_the_return_mapping_predicts(10.0)),
    ("plastic squashed", lambda: P.test_block_loaded_beyond_yield_keeps_the_strain_the_return_mapping_predicts(-10.0)),
    ("below yield", P.test_block_below_yield_moves_exactly_like_the_elastic_hencky_block),
    ("pose servo", ST.test_a_push_decays_like_a_critically_damped_oscillator),
    ("no servo drift", ST.test_without_the_servo_the_push_carries_the_body_away),
    ("response time", ST.test_a_response_time_stops_a_pushed_body_within_its_time_constant),
    ("response time per rig", ST.test_each_rig_its_own_response_time),
    # bit for bit on the CPU (the test); on CUDA the atomics add in another order each run (3.7e-9 m of 0.04 m, H100)
    ("response time soft region", lambda: np.testing.assert_allclose(
        ST._pushed_block_track(None, response_time_s=0.01, kinematic_scale=0.5, frames=6),
        ST._pushed_block_track(None, kinematic_scale=0.5, frames=6), rtol=1e-6, atol=1e-9)),
    ("stress norms", SN.test_stress_norms_match_the_closed_forms_of_a_stretch),
    ("skip idle alone", SI.test_an_avatar_alone_moves_by_lbs_alone_and_ends_where_the_simulated_one_ends),
    ("skip idle thrown ball", SI.test_a_ball_thrown_from_far_reaches_the_avatar_in_the_same_frame_and_leaves_at_the_same_speed),
    ("skip idle settles", SI.test_after_a_hit_the_avatar_is_skipped_again_once_it_has_settled),
    ("interp spinning", lambda: I.test_substep_targets_follow_the_arc_within_a_frame_and_both_modes_track_at_frame_ends(I.spinning_block)),
    ("interp leg", lambda: I.test_substep_targets_follow_the_arc_within_a_frame_and_both_modes_track_at_frame_ends(I.kicking_leg)),
    ("interp ref g2p", I.test_substep_targets_are_not_worse_with_the_reference_g2p),
    ("speed error", E.test_a_particle_faster_than_max_speed_names_frame_substep_particle_and_label),
    ("unlabelled inf", E.test_unlabelled_particles_are_named_so),
    ("speeds below", E.test_speeds_below_the_bound_run_and_the_bound_can_be_lifted),
    ("balls multi", lambda: C.test_two_equal_balls_colliding_head_on_conserve_momentum_and_exchange_it("multi_field")),
    ("balls shared", lambda: C.test_two_equal_balls_colliding_head_on_conserve_momentum_and_exchange_it("shared")),
    ("old nonfinite", T.test_nonfinite_state_raises_with_frame_and_particle),
    ("old rigid rotation dec", lambda: T.test_kinematic_rigid_rotation("decoupled")),
    ("old apic L", T.test_apic_keeps_angular_momentum_and_pic_loses_it),
    ("old multi-field blocks", T.test_multi_field_contact_conserves_momentum_and_lets_bodies_separate),
    ("landing on ground", T.test_a_driven_body_landing_as_commanded_is_not_stopped_early_by_the_ground),
    ("free fall", T.test_free_fall_follows_half_g_t_squared),
    ("slope friction stays", lambda: T.test_block_on_a_slope_stays_below_the_friction_angle_and_slides_above(20.0, False)),
]
t0 = time.time()
for name, fn in runs:
    t = time.time()
    try:
        fn(); print(f"PASS {name} ({time.time() - t:.1f}s)", flush=True)
    except Exception:
        print(f"FAIL {name}"); traceback.print_exc()

# NaN injected at substep 3 of frame 1, graphs off (the injection is host code)
try:
    solver, ps = E.two_bodies()
    solver.use_cuda_graphs = False
    solver.advance_frame()
    orig = solver.particles_to_grid; calls = []
    def poisoned(dt, *state):
        if len(calls) == 3:
            x = solver.positions(); x[40] = np.nan; solver.set_positions(x)
        calls.append(dt); orig(dt, *state)
    solver.particles_to_grid = poisoned
    try:
        solver.advance_frame(); print("FAIL nan: no error")
    except SOL.SimulationError as e:
        print("nan message:", e)
except Exception:
    traceback.print_exc()

# Graph replay of per-substep kinematics == host loop
def leg_solver(mode):
    thigh = I.block([-0.04, 0.5, -0.04], [0.08, 0.3, 0.08], 0.02); shin = I.block([-0.04, 0.2, -0.04], [0.08, 0.3, 0.08], 0.02)
    ps = SOL.ParticleSet.concatenate([thigh, shin]); n = len(ps)
    joint = np.r_[np.zeros(len(thigh)), np.ones(len(shin))].astype(np.int32)
    hip, knee = np.array([0.0, 0.8, 0.0]), np.array([0.0, 0.5, 0.0])
    motion = lambda t: np.stack([I.rotation_about(hip, 2, np.radians(25.0) * t), I.rotation_about(hip, 2, np.radians(25.0) * t) @ I.rotation_about(knee, 2, np.radians(-30.0) * t)])
    targets = np.stack([motion(f) for f in range(6)]).astype(np.float32)
    rig = SOL.KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), joint[:, None], np.ones((n, 1), np.float32),
                         np.array([-1, 0], np.int32), np.arange(n, dtype=np.int32), joint, targets, heads=np.stack([hip, knee]).astype(np.float32))
    return SOL.MPMSolver(ps, SOL.GridSpec.from_bounds([-0.8, 0.0, -0.2], [0.8, 1.4, 0.2], 0.025),
                       SOL.SolverOptions(frame_dt=0.02, substeps=20, gravity=(0, 0, 0), ground_y=-np.inf, kinematic_interpolation=mode), [rig])
for mode in ("frame", "substep"):
    a, b = leg_solver(mode), leg_solver(mode)
    b.use_cuda_graphs = False
    for _ in range(5):
        a.advance_frame(); b.advance_frame()
    print(f"graph vs loop ({mode}): max |dx| {np.abs(a.positions() - b.positions()).max():.3g} m, graphs {list(a._graphs)}")

# Timing: 125k-particle spinning block, frame vs substep interpolation (graphs on)
for mode in ("frame", "substep"):
    ps = I.block([-0.1, 0.3, -0.1], [0.2, 0.2, 0.2], 0.004); n = len(ps)
    c = np.array([0.0, 0.4, 0.0])
    targets = np.stack([I.rotation_about(c, 1, np.radians(5.0) * f)[None] for f in range(13)]).astype(np.float32)
    rig = SOL.KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), np.zeros((n, 1), np.int32), np.ones((n, 1), np.float32),
                         np.array([-1], np.int32), np.arange(n, dtype=np.int32), np.zeros(n, np.int32), targets)
    s = SOL.MPMSolver(ps, SOL.GridSpec.from_bounds([-0.3, 0.1, -0.3], [0.3, 0.7, 0.3], 0.01),
                    SOL.SolverOptions(frame_dt=0.02, substeps=50, gravity=(0, 0, 0), kinematic_interpolation=mode), [rig])
    for _ in range(2):
        s.advance_frame()
    wp.synchronize(); t = time.perf_counter()
    for _ in range(10):
        s.advance_frame()
    wp.synchronize(); dt = time.perf_counter() - t
    print(f"timing {mode}: {n} particles, grid {s.grid.shape}: {1000 * dt / 500:.3f} ms per substep (incl. per-frame Kabsch + check)")
print(f"total {time.time() - t0:.0f}s", wp.get_device(DEVICE).name)
