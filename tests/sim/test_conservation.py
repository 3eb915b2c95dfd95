"""Momentum conservation of the MPM solver in a head-on collision of two equal elastic balls (CPU).

(Angular momentum of a spinning block under APIC, within 2% over 100 substeps, is
``tests/sim/test_solver.py::test_apic_keeps_angular_momentum_and_pic_loses_it``.)
"""

from __future__ import annotations

import numpy as np
import pytest

from sim import GridSpec, MPMSolver, ParticleSet, SolverOptions


def ball(center, radius: float, spacing: float, velocity, field: int, E: float = 2e4) -> ParticleSet:
    """Lattice particles inside a sphere, density 1000, no gravity."""
    g = np.arange(-radius + spacing / 2, radius, spacing)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x[np.linalg.norm(x, axis=1) <= radius] + center
    n = len(x)
    return ParticleSet(x.astype(np.float32), np.tile(np.asarray(velocity, np.float32), (n, 1)),
                       np.full(n, spacing**3, np.float32), np.full(n, 1000.0, np.float32), np.full(n, E, np.float32),
                       np.full(n, 0.3, np.float32), np.zeros(n, np.float32), np.full(n, -1, np.int32),
                       contact_field=np.full(n, field, np.int32))


def collide(contact: str, frames: int = 30):
    """Ball A (1 m/s) hits the equal ball B at rest head-on; per frame each ball's mean x velocity."""
    a = ball([-0.16, 0.4, 0.0], 0.05, 0.0125, (1.0, 0.0, 0.0), 0)
    b = ball([0.0, 0.4, 0.0], 0.05, 0.0125, (0.0, 0.0, 0.0), 1 if contact == "multi_field" else 0)
    ps = ParticleSet.concatenate([a, b])
    grid = GridSpec.from_bounds([-0.4, 0.2, -0.15], [0.5, 0.6, 0.15], 0.025)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.01, gravity=(0.0, 0.0, 0.0), ground_y=-np.inf), device="cpu")
    n = len(a)
    m = ps.masses
    p0 = (ps.velocities * m[:, None]).sum(0)
    history = []
    for _ in range(frames):
        solver.advance_frame()
        v = solver.velocities()
        history.append(((v[:n] * m[:n, None]).sum(0) / m[:n].sum(), (v[n:] * m[n:, None]).sum(0) / m[n:].sum(),
                        (v * m[:, None]).sum(0)))
    assert solver.escaped_count == 0
    return np.array(history), p0, solver, n


@pytest.mark.parametrize("contact", ["multi_field", "shared"])
def test_two_equal_balls_colliding_head_on_conserve_momentum_and_exchange_it(contact):
    history, p0, solver, n = collide(contact)
    total = history[:, 2]
    drift = np.abs(total - p0).max() / np.linalg.norm(p0)
    va, vb = history[-1, 0, 0], history[-1, 1, 0]
    print(f"{contact}: max momentum drift {100 * drift:.4f}% ; final velocities A {va:.3f} m/s, B {vb:.3f} m/s "
          f"(restitution {vb - va:.2f})")
    assert drift < 0.01  # total momentum conserved within 1% at every frame
    assert np.abs(history[:, :2, 1:]).max() < 0.01  # head-on: no sideways motion appears
    # momentum passed from A to B: equal masses exchange it (ideal elastic: A 0, B 1 m/s; fully
    # plastic: both 0.5 m/s); part of the energy stays in the balls' vibrations
    assert vb > 0.7 and va < 0.3
    assert np.all(np.abs(history[-5:, :2, 0] - history[-1, :2, 0]) < 0.01)  # the balls have parted: speeds settled
    x = solver.positions()
    assert x[:n, 0].max() < x[n:, 0].min()  # no interpenetration, and they moved apart


def _devices() -> list:
    import warp as wp

    return ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


@pytest.mark.parametrize("device", _devices())
@pytest.mark.parametrize("shared_scatter", [False, True])
def test_p2g_puts_every_particles_mass_and_momentum_on_the_grids(device, shared_scatter):
    """One P2G of the driven block pushing into the free one (``test_active_region.contact_scene``): the grids
    hold the particles' total mass and momentum, physics and kinematic, as the quadratic B-spline's weights
    sum to 1 and its affine and stress terms to 0 about each particle (mass and momentum share a node's vec4,
    added with one vector atomic on sm_90: a lost or misplaced component would show here); with CUDA's
    shared-memory window per block too (``shared_scatter``; the CPU scatters particle by particle)."""
    from test_active_region import contact_scene

    solver = contact_scene(True, device=device, shared_scatter=shared_scatter)
    for _ in range(2):
        solver.advance_frame()  # some stress, affine velocity and a kinematic field
    dt = 1e-4
    solver.begin_frame()
    solver.clear_grids()
    solver.particles_to_grid(dt)
    grids = solver.grid_numpy()
    m = solver.model.mass.numpy().astype(np.float64)
    v = solver.velocities().astype(np.float64)
    vk = solver.state.kinematic_velocity.numpy().astype(np.float64)
    gravity = np.asarray(solver.options.gravity) * solver.model.gravity_scale.numpy()[:, None]
    driven = solver.model.kinematic_field.numpy() == 0
    np.testing.assert_allclose(grids["mass"].sum(), m.sum(), rtol=1e-5)
    np.testing.assert_allclose(grids["momentum"].reshape(-1, 3).sum(0), (m[:, None] * (v + dt * gravity)).sum(0),
                               rtol=1e-4, atol=1e-6 * m.sum())
    np.testing.assert_allclose(grids["kinematic_mass"].sum(), m[driven].sum(), rtol=1e-5)
    np.testing.assert_allclose(grids["kinematic_momentum"].reshape(-1, 3).sum(0), (m[driven, None] * vk[driven]).sum(0),
                               rtol=1e-4, atol=1e-6 * m.sum())
    assert np.abs(grids["momentum"]).max() > 0 and np.abs(vk[driven]).max() > 0.5  # the scene moves
    assert np.abs(solver.stress_norms()).max() > 0  # and carries stress
