"""The CPU path's speed-ups change no result: G2P in chunks on threads and the grid in slabs give the same
state bit for bit for any thread count; the kinematic grid's mass shared with the physics grid equals a
scatter of its own; the fixed-corotated stress near a rotation (Newton's polar iteration, no SVD) equals the
SVD's."""

from __future__ import annotations

import numpy as np
import pytest
from test_active_region import contact_scene, record

from sim import MPMSolver
from sim import solver as solver_module


def _run(monkeypatch, threads: int | None, workers: str | None = None, frames: int = 6, share: bool = True):
    for name in ("MIN_CHUNK_PARTICLES", "MIN_SPLIT_P2G_PARTICLES", "MIN_SLAB_NODES"):  # threads even for this small scene
        monkeypatch.setattr(solver_module, name, 0)
    if workers is not None:
        monkeypatch.setenv("PIAVATAR_SIM_WORKERS", workers)
    if not share:
        monkeypatch.setattr(MPMSolver, "_kinematic_mass_is_physics_mass", staticmethod(lambda *a: False))
    solver = contact_scene(True, frames=frames)
    solver.options.cpu_threads = threads
    solver._setup_cpu_chunks(threads)
    states, _ = record(solver, frames)
    impulses = solver.take_contact_impulses()
    monkeypatch.undo()
    return solver, states, impulses


def test_small_scenes_run_in_one_thread():
    solver = contact_scene(True)
    assert len(solver._chunks) == 1 and solver.num_particles < solver_module.MIN_CHUNK_PARTICLES


def test_any_thread_count_gives_the_same_state_bit_for_bit(monkeypatch):
    one, ref, ref_impulse = _run(monkeypatch, 1)
    assert len(one._chunks) == 1
    assert np.linalg.norm(ref_impulse[1]) > 0.01  # the blocks meet: contact impulses are summed per slab
    for threads, workers in ((2, None), (3, "1"), (5, "2"), (None, "3")):
        solver, states, impulse = _run(monkeypatch, threads, workers)
        assert len(solver._chunks) == (threads or 3)
        for a, b in zip(ref, states):
            for name in a:
                assert np.array_equal(a[name], b[name]), (threads, workers, name)
        assert np.array_equal(impulse, ref_impulse)


def test_the_shared_kinematic_mass_equals_its_own_scatter(monkeypatch):
    shared, a, _ = _run(monkeypatch, 2)
    own, b, _ = _run(monkeypatch, 2, share=False)
    assert shared.kinematic_mass_shared and not own.kinematic_mass_shared
    assert not np.any(shared.kinematic_node.numpy()[..., 3]) and np.any(own.kinematic_node.numpy()[..., 3])  # scattered once
    for sa, sb in zip(a, b):
        for name in sa:
            assert np.array_equal(sa[name], sb[name]), name


def test_a_kinematic_field_over_two_contact_fields_keeps_its_own_mass():
    kinematic = np.array([0, 0, -1, -1])
    assert MPMSolver._kinematic_mass_is_physics_mass(kinematic, np.array([0, 0, 1, 1]), 1)
    assert not MPMSolver._kinematic_mass_is_physics_mass(kinematic, np.array([0, 0, 0, 1]), 1)  # shared grid
    assert not MPMSolver._kinematic_mass_is_physics_mass(np.array([0, -1, -1, -1]), np.array([0, 0, 1, 1]), 1)
    assert not MPMSolver._kinematic_mass_is_physics_mass(kinematic, np.array([0, 0, 1, 1]), 0)


def test_a_bad_particle_in_a_later_chunk_is_named_with_its_own_index(monkeypatch):
    solver, _, _ = _run(monkeypatch, 3, frames=1)
    assert len(solver._chunks) == 3
    bad = solver._chunks[2][0] + 5
    x = solver.state.x.numpy()
    x[bad] = np.nan  # P2G skips it (nothing spreads to its neighbours), G2P reports it
    solver.state.x.assign(x)
    solver.reset_health()
    solver.substep(1e-4)
    substep, key = (int(k) for k in solver._health.numpy())
    assert (substep, key) == (0, bad * 8 + 1), (substep, key, bad)
    with pytest.raises(Exception, match=str(bad)):
        solver.check_health(1)


def _polar_cases() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(11)
    q = np.linalg.qr(rng.normal(size=(40, 3, 3)))[0]
    q *= np.sign(np.linalg.det(q))[:, None, None]  # rotations
    near = q @ (np.eye(3) + 0.04 * rng.normal(size=(40, 3, 3)))  # strains of a few %: the polar iteration
    far = q @ (np.eye(3) + 0.6 * rng.normal(size=(40, 3, 3)))  # large or inverted: the SVD
    return {"near": near, "far": far}


@pytest.mark.parametrize("case", ["near", "far"])
def test_fixed_corotated_stress_matches_the_svd_reference(case):
    import sim_kernels as K
    import warp as wp

    from sim.materials import MATERIALS

    F = _polar_cases()[case]
    mu, lam = 3.0e4, 5.0e4
    F_wp = wp.array(F.astype(np.float32), dtype=wp.mat33, device="cpu")
    out = wp.zeros(len(F), dtype=wp.mat33, device="cpu")
    wp.launch(K.evaluate_stress, len(F), inputs=[F_wp, mu, lam, MATERIALS["fixed_corotated"], out], device="cpu")
    u, s, vt = np.linalg.svd(F.astype(np.float32).astype(np.float64))
    d = np.ones((len(F), 3))
    d[:, 2] = np.sign(np.linalg.det(u @ vt))  # rotation-variant SVD: proper U V^T, the smallest s signed
    s = s * d
    u = u * d[:, None, :]
    J = np.prod(s, axis=1)
    ref = 2 * mu * np.einsum("nij,nj,nkj->nik", u, s * s - s, u) + (lam * (J - 1) * J)[:, None, None] * np.eye(3)
    near = np.linalg.norm(np.swapaxes(F, 1, 2) @ F - np.eye(3), axis=(1, 2)) < 0.5
    assert near.all() if case == "near" else (~near).sum() > 30
    scale = np.abs(ref).max(axis=(1, 2), keepdims=True) + mu
    np.testing.assert_allclose(out.numpy() / scale, ref / scale, atol=2e-5)
