"""Run-stopping checks of the MPM solver: NaN/Inf and speed bound, named by frame, substep, particle, label (CPU)."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import lattice_block

from sim import GridSpec, MPMSolver, ParticleSet, SimulationError, SolverOptions


def block(lower, size, spacing, label_names=(), label=-1) -> ParticleSet:
    """A lattice block (no gravity, undriven) whose particles all carry ``label``."""
    return lattice_block(lower, size, spacing, gravity=0.0, label=label, label_names=label_names)


def two_bodies(**options) -> tuple[MPMSolver, ParticleSet]:
    """A 'torso'/'left_arm' labelled body and a 'ball' far from it."""
    body = block([-0.2, 0.3, -0.05], [0.1, 0.1, 0.1], 0.025, ("torso", "left_arm"), 0)
    body.labels[len(body) // 2:] = 1
    ball = block([0.15, 0.3, -0.05], [0.05, 0.05, 0.05], 0.025, ("ball",), 0)
    ps = ParticleSet.concatenate([body, ball])
    grid = GridSpec.from_bounds([-0.5, 0.0, -0.3], [0.5, 0.8, 0.3], 0.05)
    opts = dict(frame_dt=0.01, substeps=5, gravity=(0.0, 0.0, 0.0))
    opts.update(options)
    return MPMSolver(ps, grid, SolverOptions(**opts), device="cpu"), ps


def test_concatenate_merges_label_names():
    _, ps = two_bodies()
    assert ps.label_names == ("torso", "left_arm", "ball")
    assert set(np.unique(ps.labels)) == {0, 1, 2}
    again = ParticleSet.concatenate([ps, block([0, 0, 0], [0.05, 0.05, 0.05], 0.025, ("ball", "x"), 1),
                                     block([0, 0, 0], [0.05, 0.05, 0.05], 0.025)])
    assert again.label_names == ("torso", "left_arm", "ball", "x")
    assert np.all(again.labels[len(ps):len(ps) + 8] == 3) and np.all(again.labels[-8:] == -1)


def test_labels_are_validated():
    with pytest.raises(ValueError, match=r"labels must lie in \[-1, 0\]"):
        block([0, 0, 0], [0.05, 0.05, 0.05], 0.025, ("ball",), 1)


def test_nan_injected_at_a_substep_names_frame_substep_particle_and_label():
    solver, ps = two_bodies()
    victim, at_substep = 40, 3
    assert ps.label_names[ps.labels[victim]] == "left_arm"
    solver.advance_frame()  # frame 0 is clean
    original = solver.particles_to_grid
    calls = []

    def poisoned(dt, *state):
        if len(calls) == at_substep:  # before substep 3 of frame 1
            x = solver.positions()
            x[victim] = np.nan
            solver.set_positions(x)
        calls.append(dt)
        original(dt, *state)

    solver.particles_to_grid = poisoned
    with pytest.raises(SimulationError, match=r"^frame 1: particle 40 \(label 'left_arm'\) has a non-finite position "
                                              r"after substep 3 of 5$"):
        solver.advance_frame()
    assert len(calls) == 5  # the frame ran to its end: the check reads the device once per frame


def test_a_particle_faster_than_max_speed_names_frame_substep_particle_and_label():
    solver, ps = two_bodies(max_speed_mps=100.0)
    ball = np.flatnonzero(ps.labels == 2)
    v = solver.velocities()
    v[ball] = (300.0, 0.0, 0.0)
    solver.state.v.assign(v)
    with pytest.raises(SimulationError, match=rf"^frame 0: particle {ball[0]} \(label 'ball'\) has a speed above "
                                              r"max_speed_mps=100 m/s \(fastest such particle 300 m/s\) after "
                                              r"substep 0 of 5$"):
        solver.advance_frame()


def test_speeds_below_the_bound_run_and_the_bound_can_be_lifted():
    solver, ps = two_bodies(max_speed_mps=400.0, frame_dt=0.001)
    v = solver.velocities()
    v[ps.labels == 2] = (300.0, 0.0, 0.0)
    solver.state.v.assign(v)
    solver.advance_frame()  # 300 m/s < 400 m/s: no error
    with pytest.raises(ValueError, match=r"max_speed_mps must be > 0"):
        SolverOptions(max_speed_mps=0.0)
    SolverOptions(max_speed_mps=float("inf"))


def test_unlabelled_particles_are_named_so():
    ps = block([0.0, 0.5, 0.0], [0.1, 0.1, 0.1], 0.025)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.4, 0.8, 0.4], 0.05)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, substeps=2), device="cpu")
    x = solver.positions()
    x[5] = np.inf
    solver.state.x.assign(x)
    with pytest.raises(SimulationError, match=r"frame 0: particle 5 \(label unlabelled\) has a non-finite position "
                                              r"after substep 0 of 2"):
        solver.advance_frame()
    with pytest.raises(SimulationError, match=r"frame 0: particle 5 \(label unlabelled\) has a non-finite"):
        solver.check_finite()  # the full scan agrees


def test_labels_and_yield_stress_survive_a_saved_scene_and_old_files_get_defaults(tmp_path):
    from pipeline.scene import Scene, load_scene, save_scene

    _, ps = two_bodies()
    ps.yield_stress[:3] = 5.0
    path = save_scene(tmp_path / "s.npz", Scene(ps, GridSpec.from_bounds([-1, 0, -1], [1, 1, 1], 0.1), [], [], [], [],
                                                 0.01, 3))
    back = load_scene(path).particles
    assert back.label_names == ps.label_names
    np.testing.assert_array_equal(back.labels, ps.labels)
    np.testing.assert_array_equal(back.yield_stress, ps.yield_stress)
    with np.load(path) as z:  # a scene written before these fields existed
        new_fields = ("particles.yield_stress", "particles.labels", "particles.label_names")
        old = {k: z[k] for k in z.files if k not in new_fields}
    np.savez(path, **old)
    back = load_scene(path).particles
    assert back.label_names == () and np.all(back.labels == -1) and not back.yield_stress.any()


def test_sim_config_keys_reach_the_solver_options():
    from pipeline.config import ConfigError, config_from_dict, solver_options

    cfg = config_from_dict({"sim": {"kinematic_interpolation": "substep", "max_speed_mps": 50}})
    opts = SolverOptions(**solver_options(cfg))
    assert opts.kinematic_interpolation == "substep" and opts.max_speed_mps == 50.0
    assert SolverOptions(**solver_options(config_from_dict({}))).kinematic_interpolation == "frame"
    with pytest.raises(ConfigError, match=r"sim\.max_speed_mps: must be > 0, got 0"):
        config_from_dict({"sim": {"max_speed_mps": 0}})
    with pytest.raises(ConfigError, match=r"sim\.kinematic_interpolation: must be one of 'frame', 'substep'"):
        config_from_dict({"sim": {"kinematic_interpolation": "linear"}})
