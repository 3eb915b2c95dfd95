"""Skipping what the scene doesn't need (``SolverOptions.skip_idle``, ``sim.idle``): a driven block that
touches nothing moves by LBS alone and ends where the always-simulated block ends; a ball thrown from
far reaches it in the same frame and leaves at the same speed; an object at rest sleeps."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import lattice_block, rotation_about, rotation_y

from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions
from sim.idle import SETTLED_MAX

FRAME_DT = 0.02


def _scene_parts(skip_idle: bool, *, frames: int, ball_velocity=(0.0, 0.0, 0.0), ball_x: float = 1.2, settle_time_s=0.1,
           spin: bool = True, ball_gravity: float = 0.0, method: str = "decoupled"):
    """A driven block (rig 0, body 0) turning 30 degrees about its centre over the clip (or standing), and a
    ball (body 1) of radius 0.08 m centred ``ball_x`` m along +x from the block's centre:
    ``(particles, grid, options, rigs)`` and the block's particle count."""
    block = lattice_block([-0.1, 0.3, -0.1], [0.2, 0.2, 0.2], 0.025, E=1e4, nu=0.3, gravity=0.0, field=0)
    ball = lattice_block([ball_x - 0.08, 0.32, -0.08], [0.16, 0.16, 0.16], 0.025, E=2e4, nu=0.3, gravity=ball_gravity)
    inside = np.linalg.norm(ball.positions - np.array([ball_x, 0.4, 0.0]), axis=1) <= 0.08
    ball = ParticleSet(*[getattr(ball, f)[inside] if isinstance(getattr(ball, f), np.ndarray) else getattr(ball, f)
                         for f in ParticleSet.__dataclass_fields__])
    ball.velocities[:] = ball_velocity
    block.body = np.zeros(len(block), np.int32)
    ball.body = np.ones(len(ball), np.int32)
    ps = ParticleSet.concatenate([block, ball])
    center = np.array([0.0, 0.4, 0.0])
    angles = np.linspace(0, np.radians(30.0) if spin else 0.0, frames + 1)
    targets = np.stack([rotation_about(center, rotation_y(a))[None] for a in angles]).astype(np.float32)
    n = len(block)
    rig = KinematicRig(np.arange(n, dtype=np.int32), block.positions.copy(), np.zeros((n, 1), np.int32),
                       np.ones((n, 1), np.float32), np.array([-1], np.int32), np.arange(n, dtype=np.int32),
                       np.zeros(n, np.int32), targets)
    grid = GridSpec.from_bounds([-0.4, 0.0, -0.4], [1.6, 0.8, 0.4], 0.025)
    opts = SolverOptions(method=method, frame_dt=FRAME_DT, gravity=(0.0, -9.81, 0.0), ground_y=0.0,
                         settle_time_s=settle_time_s, skip_idle=skip_idle)
    return (ps, grid, opts, [rig]), n


def _scene(skip_idle: bool, **kw):
    """``_scene_parts``' solver (on the CPU) and the block's particle count."""
    (ps, grid, opts, rigs), n = _scene_parts(skip_idle, **kw)
    return MPMSolver(ps, grid, opts, rigs, device="cpu"), n


def _run(solver: MPMSolver, frames: int):
    """Per frame: positions at its start, substeps run; and the plans (skip_idle) or None."""
    xs, steps = [solver.positions().copy()], []
    for _ in range(frames):
        solver.begin_frame()
        steps.append(solver.finish_frame())
        xs.append(solver.positions().copy())
    plans = solver.idle.history if solver.idle is not None else None
    return np.array(xs), np.array(steps), plans


def test_an_avatar_alone_moves_by_lbs_alone_and_ends_where_the_simulated_one_ends():
    frames = 20
    on, n = _scene(True, frames=frames)
    off, _ = _scene(False, frames=frames)
    x_on, steps_on, plans = _run(on, frames)
    x_off, steps_off, _ = _run(off, frames)
    # The block is never simulated (nothing near it, its response zero); the ball, weightless and at rest in
    # free space, moves ballistically (by nothing) until it has been at rest SLEEP_FRAMES frames, then
    # sleeps: no substep at all.
    assert [p.reasons[0] for p in plans] == ["settled"] * frames
    assert [p.reasons[1] for p in plans[:10]] == ["ballistic"] * 10 and [p.reasons[1] for p in plans[10:]] == ["asleep"] * 10
    assert np.all(steps_on == 0) and np.all(steps_off > 0)
    # Where the simulated block goes, the skipped one goes (float32 rounding of one LBS each frame) ...
    np.testing.assert_allclose(x_on[:, :n], x_off[:, :n], atol=2e-5)
    # ... and that is its LBS target, every frame.
    d = on.driver
    for f in (5, frames):
        T = d.targets_host[f, 0].astype(np.float64)
        target = d.canonical.numpy() @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(x_on[f, :n], target, atol=2e-5)
    # The resting ball did not move in either run while awake; asleep it stays where it was.
    np.testing.assert_allclose(x_on[:, n:], x_off[:, n:], atol=1e-4)
    assert np.all(on.deformation_gradients()[:n] == np.eye(3, dtype=np.float32))


def test_a_ball_thrown_from_far_reaches_the_avatar_in_the_same_frame_and_leaves_at_the_same_speed():
    frames = 30
    kw = dict(frames=frames, ball_velocity=(-3.0, 0.0, 0.0), ball_x=1.3, spin=False)
    on, n = _scene(True, **kw)
    off, _ = _scene(False, **kw)
    x_on, steps_on, plans = _run(on, frames)
    x_off, _, _ = _run(off, frames)
    ball_on, ball_off = x_on[:, n:].mean(1), x_off[:, n:].mean(1)
    speed_on = np.diff(ball_on[:, 0]) / FRAME_DT
    speed_off = np.diff(ball_off[:, 0]) / FRAME_DT
    hit_on = int(np.argmax(speed_on > -2.5))  # the first frame the ball is slowed: contact
    hit_off = int(np.argmax(speed_off > -2.5))
    assert hit_on == hit_off and 10 < hit_on < 25, (speed_on, speed_off)
    # The block was skipped while the ball flew at it from far (ballistically, with no grid), both were
    # simulated for the contact.
    reasons = [p.reasons[0] for p in plans]
    assert reasons[:5] == ["settled"] * 5 and "contact" in reasons[hit_on - 2: hit_on + 1], reasons
    assert [p.reasons[1] for p in plans[:5]] == ["ballistic"] * 5 and np.all(steps_on[:5] == 0)
    np.testing.assert_allclose(speed_on, speed_off, atol=0.02 * 3.0)
    np.testing.assert_allclose(ball_on, ball_off, atol=2e-3)
    assert np.abs(x_on[:, :n] - x_off[:, :n]).max() < 2e-3  # the struck block, within the tolerance


def test_after_a_hit_the_avatar_is_skipped_again_once_it_has_settled():
    frames = 60
    kw = dict(frames=frames, ball_velocity=(-3.0, 0.0, 0.0), ball_x=0.6, spin=False, settle_time_s=0.05)
    on, n = _scene(True, **kw)
    off, _ = _scene(False, **kw)
    x_on, steps_on, plans = _run(on, frames)
    x_off, steps_off, _ = _run(off, frames)
    reasons = [p.reasons[0] for p in plans]
    first_live = reasons.index("contact")
    back = first_live + reasons[first_live:].index("settled")
    assert back < frames - 5, reasons  # the servo settled it (tau 0.05 s) after the ball left
    assert all(r == "settled" for r in reasons[back:]), reasons
    # Settled: within the tolerance of its pose on average, SETTLED_MAX tolerances at most ...
    T = on.driver.targets_host[back, 0].astype(np.float64)
    target = on.driver.canonical.numpy() @ T[:3, :3].T + T[:3, 3]
    dist = np.linalg.norm(x_on[back, :n] - target, axis=1)
    tol = on.options.skip_idle_tolerance_m
    assert dist.mean() <= tol and 1e-4 < dist.max() <= SETTLED_MAX * tol, (dist.mean(), dist.max())
    # ... and from there on it stays within the tolerance of the simulated block (measured: 0.67 mm on
    # average, 0.76 mm at most: the simulated one still wobbles about its pose; before, they are the same).
    gap = np.linalg.norm(x_on[:, :n] - x_off[:, :n], axis=2)
    assert gap[:back].max() < 1e-5 and gap[back:].mean(1).max() < tol and gap.max() < 2 * tol, gap.max(1)


def test_skip_idle_is_off_for_methods_whose_driven_bodies_carry_stress():
    assert _scene(True, frames=4)[0].idle is not None
    for method in ("basic", "no_stress"):
        solver, _ = _scene(True, frames=4, method=method)
        assert solver.idle is None and solver.frame_plan is None
    with pytest.raises(ValueError, match="skip_idle_tolerance_m must be > 0"):
        SolverOptions(skip_idle=True, skip_idle_tolerance_m=0.0)


def test_a_ball_in_free_flight_under_gravity_moves_ballistically_as_the_simulated_one():
    frames = 12  # thrown up and away from the block: nothing near, well above the ground
    kw = dict(frames=frames, ball_velocity=(2.0, 2.0, 0.0), ball_x=0.6, spin=False, ball_gravity=1.0)
    on, n = _scene(True, **kw)
    off, _ = _scene(False, **kw)
    x_on, steps_on, plans = _run(on, frames)
    x_off, steps_off, _ = _run(off, frames)
    assert all(p.reasons == ["settled", "ballistic"] for p in plans) and np.all(steps_on == 0)
    t = FRAME_DT * np.arange(frames + 1)
    analytic = x_on[0, n:].mean(0) + np.outer(t, [2.0, 2.0, 0.0]) + 0.5 * np.outer(t**2, [0.0, -9.81, 0.0])
    np.testing.assert_allclose(x_on[:, n:].mean(1), analytic, atol=1e-5)  # exact free flight
    # The substeps' symplectic Euler falls T^2 g / (2 n) further per frame (n substeps), the only difference.
    fall = x_on[:, n:].mean(1)[:, 1] - x_off[:, n:].mean(1)[:, 1]
    expected = np.cumsum([0.0] + [9.81 * FRAME_DT**2 / (2 * k) for k in steps_off])
    np.testing.assert_allclose(fall, expected, atol=2e-5)
    assert np.abs(x_on[:, n:].mean(1)[:, [0, 2]] - x_off[:, n:].mean(1)[:, [0, 2]]).max() < 1e-5
    np.testing.assert_allclose(on.velocities()[n:], off.velocities()[n:], atol=1e-4)
