"""What a scene does not need is skipped (CPU, small scenes): no kinematic grid or driver without
rigs, no stress for particles with E = 0, grid work limited to the nodes particles occupy
(``SolverOptions.active_region``), with results equal to the whole-grid version."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from blocks import lattice_block

from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions


def block(lower, size, spacing, E=1e4, gravity=1.0, field=-1, contact=0) -> ParticleSet:
    return lattice_block(lower, size, spacing, E=E, gravity=gravity, field=field, contact=contact)


def translating_rig(ps: ParticleSet, frames: int, frame_dt: float, velocity) -> KinematicRig:
    """One joint, every particle of ``ps`` a driven bone particle, translating at ``velocity`` [m/s]."""
    n = len(ps)
    targets = np.tile(np.eye(4, dtype=np.float32), (frames + 1, 1, 1, 1))
    targets[:, 0, :3, 3] = np.outer(frame_dt * np.arange(frames + 1), velocity)
    return KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), np.zeros((n, 1), np.int32),
                        np.ones((n, 1), np.float32), np.array([-1], np.int32), np.arange(n, dtype=np.int32),
                        np.zeros(n, np.int32), targets)


# ------------------------------------------------------------------------------ nothing driven


def test_a_solver_without_rigs_has_no_driver_and_a_trivial_kinematic_grid():
    ps = block([-0.05, 0.2, -0.05], [0.1, 0.1, 0.1], 0.025)
    grid = GridSpec.from_bounds([-0.2, 0.0, -0.2], [0.2, 0.4, 0.2], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=2), device="cpu")
    assert solver.driver is None and solver.num_fields == 0
    assert solver.kinematic_node.shape == (1, 1, 1, 1)
    solver.advance_frame()
    assert solver.timing.frames == 1 and np.all(np.isfinite(solver.positions()))


def test_the_basic_method_drives_without_a_kinematic_grid():
    ps = block([-0.05, 0.2, -0.05], [0.1, 0.1, 0.1], 0.025, gravity=0.0, field=0)
    grid = GridSpec.from_bounds([-0.2, 0.0, -0.2], [0.3, 0.4, 0.2], 0.05)
    rig = translating_rig(ps, 2, 0.01, (1.0, 0.0, 0.0))
    solver = MPMSolver(ps, grid, SolverOptions(method="basic", frame_dt=0.01, substeps=2), [rig], device="cpu")
    assert solver.driver is not None and solver.num_fields == 0
    assert solver.kinematic_node.shape == (1, 1, 1, 1)


# ------------------------------------------------------------------------------ E = 0: no stress


def sheared_block(E: float, gamma: float = 2.0) -> MPMSolver:
    """A block with the shear velocity field ``v_x = gamma (y - y_c)`` and ``C = grad v`` (APIC then
    carries the linear field exactly), no gravity, no ground, fixed substeps."""
    ps = block([-0.05, 0.25, -0.05], [0.1, 0.1, 0.1], 0.0125, E=E, gravity=0.0)
    ps.velocities[:, 0] = gamma * (ps.positions[:, 1] - 0.3)
    grid = GridSpec.from_bounds([-0.2, 0.1, -0.2], [0.2, 0.5, 0.2], 0.025)
    opts = SolverOptions(frame_dt=0.005, substeps=10, gravity=(0.0, 0.0, 0.0), ground_y=-np.inf)
    solver = MPMSolver(ps, grid, opts, device="cpu")
    C = np.zeros((len(ps), 3, 3), np.float32)
    C[:, 0, 1] = gamma
    solver.state.C.assign(C)
    return solver


def run_frames(solver: MPMSolver, frames: int) -> dict:
    for _ in range(frames):
        solver.advance_frame()
    s = solver.state
    return {"x": s.x.numpy(), "v": s.v.numpy(), "F": s.F.numpy(), "C": s.C.numpy()}


def test_particles_with_zero_youngs_modulus_deform_without_restoring_force():
    gamma, frames = 2.0, 4
    free = sheared_block(0.0, gamma)
    v0 = free.velocities()
    out = run_frames(free, frames)
    t = frames * 0.005
    # no stress: F shears at gamma per second and the velocity field stays as it was
    np.testing.assert_allclose(out["F"][:, 0, 1], gamma * t, rtol=1e-4)
    F_rest = out["F"].copy()
    F_rest[:, 0, 1] = 0.0
    np.testing.assert_allclose(F_rest, np.broadcast_to(np.eye(3), F_rest.shape), atol=1e-5)
    np.testing.assert_allclose(out["v"], v0, atol=1e-5)
    # the same run with stress switched off another way (E > 0, every rest volume set to 0: the
    # stress is evaluated but scaled by zero in P2G) gives the same numbers
    zeroed = sheared_block(1e4, gamma)
    zeroed.volume.zero_()
    other = run_frames(zeroed, frames)
    for name in out:
        assert np.array_equal(out[name], other[name]), name
    # and with stress the shear is resisted
    elastic = run_frames(sheared_block(1e4, gamma), frames)
    assert np.abs(elastic["v"] - v0).max() > 1e-3
    assert elastic["F"][:, 0, 1].mean() < 0.99 * gamma * t


def test_stress_of_a_zero_modulus_particle_is_not_evaluated():
    """P2G never reads F of a particle with E = 0: a NaN F there leaves the grid finite (with
    E > 0 the same NaN reaches the grid through the stress)."""
    for E, finite in [(0.0, True), (1e4, False)]:
        solver = sheared_block(E)
        F = solver.deformation_gradients()
        F[:] = np.nan
        solver.state.F.assign(F)
        solver.clear_grids()
        solver.particles_to_grid(1e-4)
        assert np.all(np.isfinite(solver.grid_numpy()["momentum"])) == finite, E


# ------------------------------------------------------------------------------ active grid region


def contact_scene(active_region: bool | None, frames: int = 8, frame_dt: float = 0.01, device="cpu",
                  pusher_length_m: float = 0.1, target_contact: int = 1, shared_scatter: bool = False) -> MPMSolver:
    """A driven block (kinematic rig, contact field 0) sweeping along x into a free elastic block
    (contact field 1) that falls onto the ground: particles cross cells, two contact fields meet,
    the ground and a kinematic grid are in use. The pusher is ``pusher_length_m`` long along x (0.1: 512
    particles; 0.1125: 576, so a block of 256 particles holds both bodies). ``target_contact`` 0: one physics field
    for both (the kinematic grid's mass is then not the physics field's)."""
    pusher = block([-0.2, 0.05, -0.05], [pusher_length_m, 0.1, 0.1], 0.0125, E=5e4, gravity=0.0, field=0, contact=0)
    target = block([-0.06, 0.1, -0.04], [0.08, 0.08, 0.08], 0.0125, E=2e4, gravity=1.0, contact=target_contact)
    ps = ParticleSet.concatenate([pusher, target])
    rig = translating_rig(pusher, frames, frame_dt, (1.5, 0.0, 0.0))
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.2], [0.4, 0.4, 0.2], 0.025)
    opts = SolverOptions(frame_dt=frame_dt, substeps=10, contact_friction=0.2, active_region=active_region,
                         shared_scatter=shared_scatter)
    return MPMSolver(ps, grid, opts, [rig], device=device)


def snapshot(solver: MPMSolver) -> dict:
    s = solver.state
    return {"x": s.x.numpy().copy(), "v": s.v.numpy().copy(), "C": s.C.numpy().copy(), "F": s.F.numpy().copy(),
            "kinematic_velocity": s.kinematic_velocity.numpy().copy(),
            **{f"grid_{name}": value for name, value in solver.grid_numpy().items()}}


def record(solver: MPMSolver, frames: int) -> tuple[list[dict], list]:
    states, boxes = [], []

    def keep(_):
        states.append(snapshot(solver))
        boxes.append(solver.grid_region())

    for _ in range(frames):
        solver.advance_frame(on_substep=keep)
    return states, boxes


def test_the_active_region_gives_the_whole_grid_results_bit_for_bit():
    on, off = contact_scene(True), contact_scene(False)
    assert on.num_fields == 1 and on.num_bodies == 2
    # the launches as on CUDA: the boxes from the block-reduced pass (one lane a block here, not P2G) sized on the device,
    # each grid kernel a fixed launch striding over them (97 threads here: many nodes each, rows split across threads)
    as_on_cuda = contact_scene(True)
    as_on_cuda._region_hosts = None
    as_on_cuda._box_threads = 97
    assert as_on_cuda._box_on_device
    states_on, boxes = record(on, 8)
    states_off, _ = record(off, 8)
    states_cuda_like, boxes_cuda_like = record(as_on_cuda, 8)  # the box from its own block-reduced pass
    for (lo, hi), (lo2, hi2) in zip(boxes, boxes_cuda_like):
        assert np.array_equal(lo, lo2) and np.array_equal(hi, hi2)
    assert len(states_on) == 80
    for step, (a, b, c) in enumerate(zip(states_on, states_off, states_cuda_like)):
        for name in a:
            assert np.array_equal(a[name], b[name]) and np.array_equal(a[name], c[name]), (step, name)
    # the scene did what it should: the blocks met, the box moved and stayed well inside the grid
    x = states_on[-1]["x"]
    n = len(on.driver.driven.numpy())
    assert np.abs(states_on[-1]["v"][n:, 0]).max() > 0.3
    lows = np.array([lo for lo, _ in boxes])
    assert len({tuple(lo) for lo in lows}) > 3 and lows[:, 0].max() > lows[:, 0].min()
    size = np.array([hi - lo + 1 for lo, hi in boxes]).prod(1)
    assert size.max() < 0.5 * on.grid.num_nodes
    assert x[:, 1].min() >= 0.0


def test_each_field_is_zero_outside_its_own_box():
    """Every physics and kinematic field is zero outside its own box (``region`` row f, row B + g), after P2G and
    after the grid update alike, and has mass inside it; the two bodies' boxes differ (the grid work of a field
    follows its own box, not the box around all bodies)."""
    solver = contact_scene(True, frames=3)
    B = solver.num_bodies

    def inside(row) -> np.ndarray:
        lo, hi = row[:3], row[3:]
        out = np.zeros(solver.grid.shape, bool)
        out[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1] = True
        return out

    def check(_):
        rows = solver.region.numpy()
        node, kinematic = solver.grid_node.numpy(), solver.kinematic_node.numpy()
        for f in range(B):
            assert not np.any(node[f][~inside(rows[f])]) and np.any(node[f][inside(rows[f])][:, 3] > 0), f
        for g in range(solver.num_fields):
            assert not np.any(kinematic[g][~inside(rows[B + g])]), g
            assert np.any(np.abs(kinematic[g][inside(rows[B + g])][:, :3]) > 0), g
        assert not np.array_equal(rows[0], rows[1])

    for _ in range(3):
        solver.advance_frame(on_substep=check)


def test_each_fields_box_is_the_box_of_its_particles_stencils():
    """Row f of ``region`` is the stencil box of physics field f's particles, row B + g that of kinematic field g's
    (clamped to the grid), whether P2G folds them (the CPU) or CUDA's block-reduced pass finds them, its blocks
    of 256 particles run as cooperative lanes, one of them holding particles of both bodies."""
    for lanes in (1, 256):
        solver = contact_scene(True, pusher_length_m=0.1125)
        contact = solver.model.contact_field.numpy()
        kinematic = solver.model.kinematic_field.numpy()
        assert np.bincount(contact)[0] % 256 != 0  # a block of 256 particles holds both bodies
        if lanes > 1:  # CUDA's block-reduced pass, its blocks run as cooperative lanes (else P2G folds the boxes)
            solver._region_hosts = None
        solver.begin_frame()
        x = solver.positions()
        with cpu_blocks(lanes > 1):
            solver.clear_grids()
            solver.particles_to_grid(1e-4)
        g = solver.grid
        xg = (x - np.asarray(g.origin, np.float32)) * np.float32(1.0 / g.dx)
        base = np.floor(xg - np.float32(0.5)).astype(int)
        top = np.asarray(g.shape) - 1
        rows = solver.region.numpy()
        for row, sel in [(0, contact == 0), (1, contact == 1), (solver.num_bodies, kinematic == 0)]:
            np.testing.assert_array_equal(rows[row, :3], np.clip(base[sel].min(0), 0, top), err_msg=f"{lanes} {row}")
            np.testing.assert_array_equal(rows[row, 3:], np.clip(base[sel].max(0) + 2, 0, top), err_msg=f"{lanes} {row}")


def test_an_odd_substep_count_leaves_the_boxes_in_the_first_buffer():
    """The boxes alternate between two buffers substep by substep (the clear empties the next P2G's); a frame of an
    odd count ends with them copied back into buffer 0, so every frame (a captured graph on CUDA) starts from the
    same buffer. The box-strided run (as on CUDA) and the CPU's equal the whole-grid run bit for bit, frame after
    frame (a clear of the wrong buffer's boxes would leave stale nodes behind)."""
    def run(active: bool, cuda_like: bool = False) -> tuple[MPMSolver, list]:
        solver = contact_scene(active)
        solver.options.substeps = 3
        if cuda_like:
            solver._region_hosts = None
            solver._box_threads = 97
        states = []
        for _ in range(4):
            solver.advance_frame()
            assert solver._region_index == 0
            states.append(snapshot(solver))
        return solver, states

    solver, cuda_like = run(True, cuda_like=True)
    _, cpu = run(True)
    _, whole = run(False)
    for frame, (a, b, c) in enumerate(zip(cuda_like, cpu, whole)):
        for name in a:
            assert np.array_equal(a[name], c[name]) and np.array_equal(b[name], c[name]), (frame, name)
    rows = solver.region.numpy()
    assert np.all(rows[:, 3:] >= rows[:, :3])  # every field's box is there
    assert np.array_equal(rows, solver._regions[1].numpy())  # copied back after the odd count


@pytest.mark.parametrize("target_contact", [1, 0])
def test_the_shared_window_scatter_gives_the_particle_scatter_sums(target_contact):
    """CUDA's P2G with blocks summed in a shared-memory window (``shared_scatter``; here 256 cooperative CPU lanes a
    block, as on CUDA) puts the same mass and momentum on every field as the particle-by-particle scatter, to float
    rounding: blocks of one avatar and its kinematic field, of the undriven block (no kinematic field) and one
    straddling both bodies (scattered particle by particle) alike, with the kinematic grid's mass the physics
    field's (two fields) or its own (one); then a frame runs to the same state."""
    def p2g(windowed: bool) -> tuple[MPMSolver, dict]:
        solver = contact_scene(True, pusher_length_m=0.1125, target_contact=target_contact, shared_scatter=True)
        if windowed:
            solver._region_hosts = None  # the boxes from P2G's block reductions, as on CUDA
        solver.begin_frame()
        with cpu_blocks(windowed):
            solver.clear_grids()
            solver.particles_to_grid(1e-4)
        return solver, solver.grid_numpy()

    solver, windowed = p2g(True)
    _, reference = p2g(False)
    # the scene's blocks of 256: which fit one field and a window (the kernel's choice, counted here)
    x, contact = solver.positions(), solver.model.contact_field.numpy()
    kinematic = solver.model.kinematic_field.numpy()
    base = np.floor((x - np.asarray(solver.grid.origin, np.float32)) * np.float32(1.0 / solver.grid.dx) - 0.5).astype(int)
    kinds = []
    for start in range(0, len(x), 256):
        rows = slice(start, start + 256)
        nodes = int(np.prod(base[rows].max(0) - base[rows].min(0) + 3))
        one = len(set(contact[rows])) == 1 and len(set(kinematic[rows])) == 1 and nodes <= 4 * 256
        kinds.append("mixed" if not one else ("driven" if kinematic[start] >= 0 else "free"))
    assert {"driven", "free", "mixed"} <= set(kinds), kinds
    assert solver.kinematic_mass_shared == (target_contact == 1)
    for name in ("mass", "momentum", "kinematic_mass", "kinematic_momentum"):
        scale = np.abs(reference[name]).max()
        assert scale > 0
        np.testing.assert_allclose(windowed[name], reference[name], rtol=0, atol=2e-6 * scale, err_msg=name)
        assert np.array_equal(windowed[name] != 0, reference[name] != 0) or name != "mass"
    # a frame of substeps with the window, as on CUDA, against the CPU's own
    on_cuda = contact_scene(True, pusher_length_m=0.1125, target_contact=target_contact, shared_scatter=True)
    on_cuda._region_hosts = None
    on_cpu = contact_scene(True, pusher_length_m=0.1125, target_contact=target_contact)
    with cpu_blocks(True):
        on_cuda.advance_frame()
    on_cpu.advance_frame()
    np.testing.assert_allclose(on_cuda.positions(), on_cpu.positions(), rtol=0, atol=1e-6)
    np.testing.assert_allclose(on_cuda.velocities(), on_cpu.velocities(), rtol=0, atol=1e-4)


@contextlib.contextmanager
def cpu_blocks(on: bool):
    """CPU launches with ``block_dim`` cooperative lanes (Warp's experimental ``enable_cpu_blocks``), as CUDA
    runs a block, instead of one."""
    import warp as wp

    saved = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = on
    try:
        yield
    finally:
        wp.config.enable_cpu_blocks = saved


def test_the_active_region_is_the_box_of_the_particles_stencils():
    solver = contact_scene(True)
    solver.begin_frame()
    x = solver.positions()
    solver.substep(1e-4)
    g = solver.grid
    xg = (x - np.asarray(g.origin, np.float32)) * np.float32(1.0 / g.dx)
    base = np.floor(xg - np.float32(0.5)).astype(int)
    lo, hi = solver.grid_region()
    np.testing.assert_array_equal(lo, np.clip(base.min(0), 0, np.asarray(g.shape) - 1))
    np.testing.assert_array_equal(hi, np.clip(base.max(0) + 2, 0, np.asarray(g.shape) - 1))
    whole = contact_scene(False)
    np.testing.assert_array_equal(np.concatenate(whole.grid_region()), [0, 0, 0, *(np.asarray(g.shape) - 1)])


def test_captured_substeps_replay_with_the_box_found_on_the_device():
    """A frame's substeps captured once as a graph (Warp's CPU capture; the solver captures on
    CUDA) and replayed every frame: the launches cover the whole grid and the box is found anew
    on the device in each substep, so the results equal the uncaptured run."""
    import warp as wp

    plain, captured = contact_scene(True), contact_scene(True)
    frames, n = 4, 10
    for _ in range(frames):
        plain.advance_frame()
    graph = None
    for _ in range(frames):
        captured.begin_frame()
        if graph is None:
            with wp.ScopedCapture(device=captured.device) as capture:
                for i in range(n):
                    captured.substep(captured.options.frame_dt / n, i, n)
            graph = capture.graph
        wp.capture_launch(graph)
        captured.complete_frame(n)
    a, b = snapshot(plain), snapshot(captured)
    assert not np.array_equal(a["x"], contact_scene(True).positions())  # it moved
    for name in a:
        assert np.array_equal(a[name], b[name]), name


def test_switching_the_kinematic_grids_off_for_a_substep_leaves_them_consistent():
    """The benchmark's ablation (``MPMSolver.without_kinematic_grids`` for some substeps): the
    kinematic grids keep the box they were last written in and are cleared there next time."""
    import contextlib

    results = []
    for active in (True, False):
        solver = contact_scene(active)
        solver.begin_frame()
        for i in range(12):
            with solver.without_kinematic_grids() if i % 3 == 1 else contextlib.nullcontext():
                solver.substep(2e-3, i, 12)
        results.append(snapshot(solver))
    for name in results[0]:
        assert np.array_equal(results[0][name], results[1][name]), name


def test_active_region_is_a_config_key():
    from pipeline.config import config_from_dict, solver_options

    assert SolverOptions().active_region is None  # on, CPU and CUDA
    assert SolverOptions(**solver_options(config_from_dict({}))).active_region is None
    assert SolverOptions(**solver_options(config_from_dict({"sim": {"active_region": False}}))).active_region is False
    assert SolverOptions(**solver_options(config_from_dict({"sim": {"active_region": True}}))).active_region is True


def test_the_active_region_defaults_to_on_for_the_cpu():
    assert contact_scene(None, frames=1).active_region is True
    assert contact_scene(False, frames=1).active_region is False


@pytest.mark.parametrize("active_region", [True, False])
def test_a_scene_without_particles_runs(active_region):
    empty = ParticleSet(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), *[np.zeros(0, np.float32)] * 5,
                        np.zeros(0, np.int32))
    grid = GridSpec.from_bounds([-0.1, 0.0, -0.1], [0.1, 0.2, 0.1], 0.05)
    solver = MPMSolver(empty, grid, SolverOptions(frame_dt=0.01, substeps=2, active_region=active_region),
                       device="cpu")
    solver.advance_frame()
    assert (solver.grid_region() is None) == active_region


# ------------------------------------------------------------------------------ CUDA (skipped without)


def _cuda_available() -> bool:
    import warp as wp

    return wp.is_cuda_available()


cuda_only = pytest.mark.skipif(not _cuda_available(), reason="needs a CUDA device")


@cuda_only
def test_cuda_active_region_matches_the_whole_grid_and_the_stencil_box():
    """On CUDA (substeps graph-captured): the box equals the stencil box exactly (integer atomics),
    and the state (also with P2G's shared-memory window, ``shared_scatter``) equals the whole-grid run up to float
    atomics' summation order (which also makes
    two runs of the same solver differ); a stale or missed node would differ by far more."""
    runs = {}
    for name, active in [("on", True), ("on_again", True), ("off", False), ("window", True)]:
        solver = contact_scene(active, device="cuda:0", pusher_length_m=0.1125, shared_scatter=name == "window")
        for _ in range(4):
            solver.advance_frame()
        runs[name] = snapshot(solver)
        if active:
            g = solver.grid
            x = solver.positions()
            solver.begin_frame()
            solver.substep(1e-4)
            xg = (x - np.asarray(g.origin, np.float32)) * np.float32(1.0 / g.dx)
            base = np.floor(xg - np.float32(0.5)).astype(int)
            top = np.asarray(g.shape) - 1
            lo, hi = solver.grid_region()
            np.testing.assert_array_equal(lo, np.clip(base.min(0), 0, top))
            np.testing.assert_array_equal(hi, np.clip(base.max(0) + 2, 0, top))
            rows = solver.region.numpy()  # each field's own box, a block straddling the two bodies included
            contact = solver.model.contact_field.numpy()
            assert np.bincount(contact)[0] % 256 != 0
            for row, sel in [(0, contact == 0), (1, contact == 1), (solver.num_bodies, solver.model.kinematic_field.numpy() == 0)]:
                np.testing.assert_array_equal(rows[row, :3], np.clip(base[sel].min(0), 0, top))
                np.testing.assert_array_equal(rows[row, 3:], np.clip(base[sel].max(0) + 2, 0, top))
    for name, atol in [("x", 1e-4), ("v", 1e-3), ("F", 1e-4), ("C", 1e-1)]:
        noise = np.abs(runs["on"][name] - runs["on_again"][name]).max()
        diff = np.abs(runs["on"][name] - runs["off"][name]).max()
        assert diff < atol, (name, diff, noise)
        window = np.abs(runs["window"][name] - runs["off"][name]).max()  # P2G's shared-memory window per block
        assert window < atol, (name, window, noise)
