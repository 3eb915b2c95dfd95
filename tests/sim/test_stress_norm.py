"""``MPMSolver.stress_norms``: the Frobenius norm of each particle's Kirchhoff stress, against the closed
forms of a uniaxial stretch for the fixed-corotated and Neo-Hookean models."""

from __future__ import annotations

import numpy as np
from blocks import lattice_block

from sim import GridSpec, MPMSolver, ParticleSet, SolverOptions
from sim.materials import MATERIALS
from sim.solver import lame_parameters


def test_stress_norms_match_the_closed_forms_of_a_stretch():
    a = lattice_block([0.0, 0.2, 0.0], [0.1, 0.1, 0.1], 0.05, E=1e5, nu=0.3, gravity=0.0)
    b = lattice_block([0.3, 0.2, 0.0], [0.1, 0.1, 0.1], 0.05, E=1e5, nu=0.3, gravity=0.0)
    b.material[:] = MATERIALS["neo_hookean"]
    ps = ParticleSet.concatenate([a, b])
    solver = MPMSolver(ps, GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.7, 0.6, 0.4], 0.05),
                       SolverOptions(ground_y=float("-inf")), device="cpu")
    assert np.all(solver.stress_norms() < 1e-5 * 1e5)  # F = I: no stress (the SVD's float32 rounding: 0.09 Pa)

    stretch = 1.2
    F = np.tile(np.diag([stretch, 1.0, 1.0]).astype(np.float32), (len(ps), 1, 1))
    solver.state.F.assign(F)
    mu, lam = (float(v[0]) for v in lame_parameters(np.array([1e5]), np.array([0.3])))
    J = stretch
    # fixed corotated: R = I, tau = 2 mu (F - I) F^T + lam (J - 1) J I
    tau_fc = np.diag([2 * mu * (stretch - 1) * stretch, 0.0, 0.0]) + lam * (J - 1) * J * np.eye(3)
    # Neo-Hookean: tau = mu (F F^T - I) + lam log(J) I
    tau_nh = mu * (np.diag([stretch**2, 1.0, 1.0]) - np.eye(3)) + lam * np.log(J) * np.eye(3)
    norms = solver.stress_norms()
    np.testing.assert_allclose(norms[: len(a)], np.linalg.norm(tau_fc), rtol=1e-5)
    np.testing.assert_allclose(norms[len(a):], np.linalg.norm(tau_nh), rtol=1e-5)
