"""``SolverOptions.kinematic_gradient = "analytic"``, the ablation without a kinematic grid: grad v_k per
particle from the bones' transforms over the frame. Analytic case: a block spun rigidly about y, whose
commanded velocity gradient is (R_y(dtheta) - I) / frame_dt everywhere; commanded motion still creates no
stress (F stays I), the kinematic grid stays empty, and contacts still act."""

from __future__ import annotations

import numpy as np
import pytest
import test_active_region as T
from blocks import rotation_y, spinning_block_solver

from gaussians.core.skinning import lbs_numpy
from sim import GridSpec, MPMSolver, ParticleSet, SolverOptions


def test_the_analytic_gradient_of_a_rigid_spin():
    solver = spinning_block_solver("decoupled", kinematic_gradient="analytic")
    solver.begin_frame()
    frame_dt, dtheta = 0.02, (np.pi / 2) / 10
    expected = (rotation_y(dtheta) - np.eye(3)) / frame_dt
    C = solver.state.kinematic_C.numpy()
    assert np.abs(expected).max() > 1.0  # the spin is not small per frame
    np.testing.assert_allclose(C, np.broadcast_to(expected, C.shape), atol=2e-4 * np.abs(expected).max())


@pytest.mark.parametrize("gradient", ["grid", "analytic"])
def test_commanded_spin_creates_no_stress_either_way(gradient):
    """Ten frames of a 90 degree spin: F stays the identity and the block is where its pose says, with the
    kinematic grid's gradient (the method) and with the bones' (the ablation)."""
    solver = spinning_block_solver("decoupled", kinematic_gradient=gradient)
    for _ in range(10):
        solver.advance_frame()
    F = solver.deformation_gradients()
    x = solver.positions()
    target = lbs_numpy(solver.driver.canonical.numpy(), np.zeros((len(x), 1), np.int32), np.ones((len(x), 1), np.float32),
                       solver.driver.targets_host[10])
    assert np.abs(F - np.eye(3)).max() < 1e-3
    assert np.linalg.norm(x - target, axis=1).mean() < 0.005
    if gradient == "analytic":
        assert np.abs(solver.kinematic_node.numpy()).max() == 0.0  # no kinematic scatter at all


def contact(gradient: str) -> MPMSolver:
    """``test_active_region.contact_scene`` with the given kinematic gradient."""
    pusher = T.block([-0.2, 0.05, -0.05], [0.1, 0.1, 0.1], 0.0125, E=5e4, gravity=0.0, field=0, contact=0)
    target = T.block([-0.06, 0.1, -0.04], [0.08, 0.08, 0.08], 0.0125, E=2e4, gravity=1.0, contact=1)
    ps = ParticleSet.concatenate([pusher, target])
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.2], [0.4, 0.4, 0.2], 0.025)
    opts = SolverOptions(frame_dt=0.01, substeps=10, contact_friction=0.2, kinematic_gradient=gradient)
    return MPMSolver(ps, grid, opts, [T.translating_rig(pusher, 8, 0.01, (1.5, 0.0, 0.0))], device="cpu")


def test_the_ablation_still_resolves_contact():
    """A driven block sweeping into a free one, without a kinematic grid: the free block is pushed as with it."""
    final = {}
    for gradient in ("grid", "analytic"):
        solver = contact(gradient)
        for _ in range(8):
            solver.advance_frame()
        n = len(solver.driver.driven.numpy())
        x, v = solver.positions(), solver.velocities()
        assert np.all(np.isfinite(x)) and np.abs(v[n:, 0]).max() > 0.3, gradient
        final[gradient] = x[n:].mean(0)
    assert np.linalg.norm(final["analytic"] - final["grid"]) < 0.01


def test_kinematic_gradient_is_checked():
    with pytest.raises(ValueError, match="kinematic_gradient must be 'grid' or 'analytic'"):
        SolverOptions(kinematic_gradient="bones")
