"""The critically damped pose servo (``SolverOptions.settle_time_s``): a response decays as the analytic
critically damped oscillator's, ``e(t) = u0 t exp(-t / tau)``; without it the body drifts at its speed."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import lattice_block

from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions


def _pushed_blocks_track(settle_time_s, rig_servo=(), blocks: int = 1, frames: int = 30, frame_dt: float = 0.02,
                         push_mps: float = 0.5, response_time_s=None, kinematic_scale=None) -> np.ndarray:
    """``blocks`` driven blocks 0.6 m apart along z (each its own rig and field), told to stand still, each
    given a sideways velocity ``push_mps`` at frame 0 (what an impact leaves); returns each centre's offset
    from its commanded pose [m] at the start of every frame, shape (frames + 1, blocks). ``kinematic_scale``:
    each rig's per-particle drive (None = full)."""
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
                                 np.arange(n, dtype=np.int32), np.zeros(n, np.int32), targets,
                                 kinematic_scale=None if kinematic_scale is None else np.full(n, kinematic_scale, np.float32)))
        start += n
    grid = GridSpec.from_bounds([-1.2, 0.0, -0.5], [1.2, 0.8, 0.5 + 0.6 * (blocks - 1)], 0.05)
    opts = SolverOptions(method="decoupled", frame_dt=frame_dt, substeps=10, gravity=(0.0, 0.0, 0.0),
                         ground_y=float("-inf"), settle_time_s=settle_time_s, rig_servo=rig_servo,
                         max_bone_deviation_deg=0.0, response_time_s=response_time_s)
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


# ------------------------------------------------------------------ response_time_s: damping within a frame


def _damped_offset(u0: float, tau: float, dt: float, substeps: int) -> np.ndarray:
    """The offset [m] after each of ``substeps`` substeps of a body whose response ``u0`` [m/s] keeps
    ``exp(-dt / tau)`` per substep (G2P damps before it advects): ``dt u0 sum_{k<=n} keep^k``."""
    keep = np.exp(-dt / tau)
    return dt * u0 * np.cumsum(keep ** np.arange(1, substeps + 1))


def test_a_response_time_stops_a_pushed_body_within_its_time_constant():
    """No per-frame servo, ``response_time_s`` 0.01 s: the push decays every substep, so the body stops
    after about ``u0 tau`` (4.5 mm: ``u0 dt keep / (1 - keep)`` with 2 ms substeps) instead of drifting
    (0.1 m in 10 frames), matching the discrete analytic offset; it does not come back (the servo's part)."""
    frame_dt, tau, u0 = 0.02, 0.01, 0.5
    e = _pushed_block_track(None, response_time_s=tau, frames=10)
    analytic = _damped_offset(u0, tau, frame_dt / 10, 10 * 10)[9::10]
    np.testing.assert_allclose(e[1:], analytic, rtol=0.01, atol=2e-5)
    keep = np.exp(-0.002 / tau)
    assert e[-1] == pytest.approx(u0 * 0.002 * keep / (1 - keep), rel=0.01)
    assert abs(e[-1] - e[-2]) < 1e-5


def test_a_response_time_and_the_servo_together_settle_with_a_smaller_peak():
    with_both = _pushed_block_track(0.1, response_time_s=0.01)
    servo_only = _pushed_block_track(0.1)
    # the push is taken out within the first frame: the peak is at most u0 tau_r (4.5 mm), not u0 tau / e (18 mm)
    assert with_both.max() < 0.0046 and servo_only.max() > 0.018
    assert abs(with_both[-1]) < 0.1 * with_both.max()  # and the servo brings the body back


def test_an_attenuated_region_keeps_its_free_response():
    """``kinematic_scale`` < 1 (a soft belly): ``response_time_s`` leaves it alone, so it is carried by its
    push exactly as without the option (bit for bit)."""
    soft = _pushed_block_track(None, response_time_s=0.01, kinematic_scale=0.5, frames=6)
    free = _pushed_block_track(None, kinematic_scale=0.5, frames=6)
    np.testing.assert_array_equal(soft, free)


def test_each_rig_its_own_response_time():
    e = _pushed_blocks_track(None, rig_servo=({"response_time_s": 0.005}, {}, {"response_time_s": None}), blocks=3,
                             frames=10, response_time_s=0.02)
    for b, tau in ((0, 0.005), (1, 0.02)):
        keep = np.exp(-0.002 / tau)  # the discrete limit u0 dt keep / (1 - keep), about u0 tau
        assert e[-1, b] == pytest.approx(0.5 * 0.002 * keep / (1 - keep), rel=0.02), (b, e[:, b])
    np.testing.assert_allclose(e[1:, 2], 0.5 * 0.02 * np.arange(1, 11), rtol=0.05)  # none: carried away


def test_response_time_options_and_errors():
    o = SolverOptions(response_time_s=0.01, rig_servo=({"response_time_s": 0.002}, {"response_time_s": None}))
    assert (o.response_time(0), o.response_time(1), o.response_time(2), o.response_time()) == (0.002, None, 0.01, 0.01)
    with pytest.raises(ValueError, match="response_time_s must be > 0"):
        SolverOptions(response_time_s=0.0)
    with pytest.raises(ValueError, match=r"rig_servo\[0\].response_time_s must be > 0"):
        SolverOptions(rig_servo=({"response_time_s": -1.0},))



def test_response_time_is_off_for_the_methods_without_a_commanded_response(caplog):
    """``basic`` has no kinematic grid (no ``v_k`` to damp toward): the same options run it without the
    damping (logged), exactly as without the option, so one config compares the methods."""
    import logging

    from sim.solver import response_rates

    ps = lattice_block([-0.1, 0.3, -0.1], [0.2, 0.2, 0.2], 0.05, E=1e4, gravity=0.0, field=0)
    n = len(ps)
    rig = KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), np.zeros((n, 1), np.int32),
                       np.ones((n, 1), np.float32), np.array([-1], np.int32), np.arange(n, dtype=np.int32),
                       np.zeros(n, np.int32), np.tile(np.eye(4, dtype=np.float32), (3, 1, 1, 1)))
    grid = GridSpec.from_bounds([-0.6, 0.0, -0.6], [0.6, 0.8, 0.6], 0.05)
    np.testing.assert_array_equal(response_rates(n, [rig], SolverOptions(response_time_s=0.01)), 100.0)
    for method, exact in (("basic", True), ("decoupled", False)):
        with caplog.at_level(logging.INFO, logger="sim.solver"):
            solver = MPMSolver(ps, grid, SolverOptions(method=method, exact_kinematics=exact, response_time_s=0.01),
                               [rig], device="cpu")
        assert not solver.model.response_rate.numpy().any()
        assert "response_time_s: off" in caplog.text
