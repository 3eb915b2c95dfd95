"""The critically damped pose servo (``SolverOptions.settle_time_s``): a response decays as the analytic
critically damped oscillator's, ``e(t) = u0 t exp(-t / tau)``; without it the body drifts at its speed."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import lattice_block

from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions


def _pushed_blocks_track(settle_time_s, rig_servo=(), blocks: int = 1, frames: int = 30, frame_dt: float = 0.02,
                         push_mps: float = 0.5) -> np.ndarray:
    """``blocks`` driven blocks 0.6 m apart along z (each its own rig and field), told to stand still, each
    given a sideways velocity ``push_mps`` at frame 0 (what an impact leaves); returns each centre's offset
    from its commanded pose [m] at the start of every frame, shape (frames + 1, blocks)."""
    parts = [lattice_block([-0.1, 0.3, -0.1 + 0.6 * b], [0.2, 0.2, 0.2], 0.025, E=1e4, nu=0.3, gravity=0.0, field=b)
             for b in range(blocks)]
    ps = ParticleSet.concatenate(parts)
    ps.velocities[:, 0] = push_mps
    targets = np.tile(np.eye(4, dtype=np.float32), (frames + 1, 1, 1, 1))
    rigs, start = [], 0
    for part in parts:
        n = len(part)
        rigs.append(KinematicRig(np.arange(start, start + n, dtype=np.int32), part.positions.copy(),
                                 np.zeros((n, 1), np.int32), np.ones((n, 1), np.float32), np.array([-1], np.int32),
                                 np.arange(n, dtype=np.int32), np.zeros(n, np.int32), targets))
        start += n
    grid = GridSpec.from_bounds([-1.2, 0.0, -0.5], [1.2, 0.8, 0.5 + 0.6 * (blocks - 1)], 0.05)
    opts = SolverOptions(method="decoupled", frame_dt=frame_dt, substeps=10, gravity=(0.0, 0.0, 0.0),
                         ground_y=float("-inf"), settle_time_s=settle_time_s, rig_servo=rig_servo,
                         max_bone_deviation_deg=0.0)
    solver = MPMSolver(ps, grid, opts, rigs, device="cpu")
    x0 = np.array([part.positions.mean(0)[0] for part in parts])

    def offsets() -> np.ndarray:
        x = solver.positions()
        return np.array([x[r.driven_particles, 0].mean() for r in rigs]) - x0

    track = [offsets()]
    for _ in range(frames):
        solver.begin_frame()
        solver.finish_frame()
        track.append(offsets())
    return np.array(track)


def _pushed_block_track(settle_time_s, **kw) -> np.ndarray:
    """One block (see ``_pushed_blocks_track``): its offset [m] per frame, shape (frames + 1,)."""
    return _pushed_blocks_track(settle_time_s, **kw)[:, 0]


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




def test_each_rig_settles_at_its_own_rate_and_a_free_one_drifts():
    """``rig_servo``: a stiff rig (tau 0.05 s), one at the global tau (0.2 s) and one with its servo off,
    pushed alike in one solver: each follows its own analytic response."""
    dt, u0 = 0.02, 0.5
    e = _pushed_blocks_track(0.2, rig_servo=({"settle_time_s": 0.05}, {}, {"settle_time_s": None}), blocks=3)
    t = dt * np.arange(len(e))
    for b, tau in ((0, 0.05), (1, 0.2)):
        analytic = u0 * t * np.exp(-t / tau)
        assert np.abs(e[:, b] - analytic).max() < 2e-3 * analytic.max(), (tau, np.c_[t, e[:, b], analytic])
        k = int(np.argmax(e[:, b]))
        assert abs(t[k] - tau) <= dt  # the peak u0 tau / e at t = tau
    # past the peak the deviation shrinks by exp(-dt / tau) per frame, times (t + dt) / t
    late = slice(15, 30)
    ratio = e[1:, 0][late] / e[:-1, 0][late]
    np.testing.assert_allclose(ratio, np.exp(-dt / 0.05) * t[1:][late] / t[:-1][late], rtol=0.02)
    np.testing.assert_allclose(e[1:, 2], u0 * t[1:], rtol=0.05)  # no servo: carried away at its speed
    assert e[-1, 0] < 0.01 * e[:, 0].max() and e[-1, 1] > 0.3 * e[:, 1].max()


def test_a_rig_override_matches_the_same_tau_given_for_all():
    one = _pushed_blocks_track(None, rig_servo=({"settle_time_s": 0.1},), frames=8)
    np.testing.assert_array_equal(one[:, 0], _pushed_blocks_track(0.1, frames=8)[:, 0])


def test_rig_servo_gains_and_errors():
    o = SolverOptions(frame_dt=0.02, settle_time_s=0.1, rig_servo=({"settle_time_s": 0.4}, {"settle_time_s": None}))
    assert o.servo_gains(0) == pytest.approx((1 - np.exp(-0.05),) * 2)
    assert o.servo_gains(1) == (0.0, 0.0) and o.servo_gains(2) == o.servo_gains() == pytest.approx((1 - np.exp(-0.2),) * 2)
    free = SolverOptions(rig_servo=({"settle_time_s": None, "pose_tracking_gain": 0.3},))
    assert free.servo_gains(0) == (0.3, 0.0)
    with pytest.raises(ValueError, match=r"rig_servo\[0\]: give either settle_time_s or pose_tracking_gain"):
        SolverOptions(settle_time_s=0.1, rig_servo=({"response_damping": 0.2},))
    with pytest.raises(ValueError, match=r"rig_servo\[1\].settle_time_s must be > 0"):
        SolverOptions(rig_servo=({}, {"settle_time_s": 0.0}))
    with pytest.raises(ValueError, match=r"rig_servo\[0\]: unknown keys \['tau'\]"):
        SolverOptions(rig_servo=({"tau": 0.1},))
    with pytest.raises(ValueError, match=r"rig_servo\[0\].pose_tracking_gain must lie in \[0, 1\], got 2"):
        SolverOptions(rig_servo=({"settle_time_s": None, "pose_tracking_gain": 2},))
    with pytest.raises(ValueError, match=r"rig_servo must have at most one entry per rig \(1\), got 2"):
        _pushed_blocks_track(0.1, rig_servo=({}, {}), frames=1)
