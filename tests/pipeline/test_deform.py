"""Gaussians follow their particles: Sigma = M Sigma_0 M^T with the limb rotation in M."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import spinning_block_solver

from pipeline.deform import GaussianDeformer
from pipeline.scene import AvatarTrack, RenderGroup, Scene


@pytest.mark.parametrize("method", ["decoupled", "basic"])
def test_rigidly_rotated_block_rotates_its_covariances(method):
    solver = spinning_block_solver(method, frames=10)
    n = solver.num_particles
    rng = np.random.default_rng(0)
    A = rng.normal(scale=0.01, size=(n, 3, 3))
    rest = (A @ A.transpose(0, 2, 1)).astype(np.float32)
    group = RenderGroup(np.arange(n, dtype=np.int32), rest, np.zeros((n, 1, 3), np.float32), np.ones(n, np.float32),
                        rig=0, skin_indices=np.zeros((n, 1), np.int32), skin_weights=np.ones((n, 1), np.float32))
    scene = Scene(None, solver.grid, [], [group], [AvatarTrack("block", 0, n)], [], 0.02, 10)
    deformer = GaussianDeformer(scene, solver)
    for _ in range(9):
        solver.advance_frame()
    solver.begin_frame()  # frame 9 starts: the recovered bone transform is the 81-degree rotation
    g = deformer()
    R = solver.driver.current.numpy()[0, :3, :3]
    expected = np.einsum("ij,njk,lk->nil", R, rest, R)
    cov = g.covariances.numpy()
    if method == "decoupled":  # F excludes the pose; the limb rotation brings it back
        np.testing.assert_allclose(cov, expected, atol=2e-6)
        np.testing.assert_allclose(g.rotations_host(), np.broadcast_to(R, (n, 3, 3)), atol=1e-3)
    else:  # F carries the commanded motion, with the stretch that basic MPM accumulates
        rel = np.linalg.norm(cov - expected, axis=(1, 2)) / np.linalg.norm(expected, axis=(1, 2))
        assert 1e-3 < np.median(rel) < 0.5, np.median(rel)
    np.testing.assert_allclose(g.means, solver.positions(), atol=0)
