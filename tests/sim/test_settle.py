"""The critically damped pose servo (``SolverOptions.settle_time_s``): a response decays as the analytic
critically damped oscillator's, ``e(t) = u0 t exp(-t / tau)``; without it the body drifts at its speed."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import lattice_block

from sim import GridSpec, KinematicRig, MPMSolver, SolverOptions


def _pushed_block_track(settle_time_s, frames: int = 30, frame_dt: float = 0.02, push_mps: float = 0.5):
    """A driven block told to stand still, given a sideways velocity ``push_mps`` at frame 0 (what an
    impact leaves); returns its centre's offset from the commanded pose [m] at the start of every frame."""
    ps = lattice_block([-0.1, 0.3, -0.1], [0.2, 0.2, 0.2], 0.025, E=1e4, nu=0.3, gravity=0.0, field=0)
    n = len(ps)
    ps.velocities[:, 0] = push_mps
    targets = np.tile(np.eye(4, dtype=np.float32), (frames + 1, 1, 1, 1))
    rig = KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), np.zeros((n, 1), np.int32),
                       np.ones((n, 1), np.float32), np.array([-1], np.int32), np.arange(n, dtype=np.int32),
                       np.zeros(n, np.int32), targets)
    grid = GridSpec.from_bounds([-1.2, 0.0, -0.5], [1.2, 0.8, 0.5], 0.05)
    opts = SolverOptions(method="decoupled", frame_dt=frame_dt, substeps=10, gravity=(0.0, 0.0, 0.0),
                         ground_y=float("-inf"), settle_time_s=settle_time_s, max_bone_deviation_deg=0.0)
    solver = MPMSolver(ps, grid, opts, [rig], device="cpu")
    x0 = ps.positions.mean(0)
    offsets = []
    for _ in range(frames):
        offsets.append(float(solver.positions().mean(0)[0] - x0[0]))
        solver.begin_frame()
        solver.finish_frame()
    offsets.append(float(solver.positions().mean(0)[0] - x0[0]))
    return np.array(offsets)


def test_a_push_decays_like_a_critically_damped_oscillator():
    tau, dt, u0 = 0.1, 0.02, 0.5
    e = _pushed_block_track(tau)
    t = dt * np.arange(len(e))
    analytic = u0 * t * np.exp(-t / tau)
    peak = analytic.max()  # u0 tau / e at t = tau
    assert np.abs(e - analytic).max() < 1e-3 * peak, np.c_[t, e, analytic]  # measured: 4e-6
    assert e.max() < 1.2 * peak and np.argmax(e) in (4, 5, 6)
    assert abs(e[-1]) < 0.05 * peak  # settled after 6 time constants
    assert np.all(e > -0.02 * peak)  # no overshoot


def test_without_the_servo_the_push_carries_the_body_away():
    e = _pushed_block_track(None)
    t = 0.02 * np.arange(len(e))
    np.testing.assert_allclose(e[1:], 0.5 * t[1:], rtol=0.05)


def test_settle_time_replaces_the_two_gains():
    o = SolverOptions(frame_dt=0.02, settle_time_s=0.1)
    g, d = o.servo_gains()
    assert g == d == pytest.approx(1 - np.exp(-0.2))
    assert SolverOptions(pose_tracking_gain=0.3).servo_gains() == (0.3, 0.0)
    with pytest.raises(ValueError, match="either settle_time_s or pose_tracking_gain"):
        SolverOptions(settle_time_s=0.1, response_damping=0.2)
    with pytest.raises(ValueError, match="settle_time_s must be > 0"):
        SolverOptions(settle_time_s=0.0)


