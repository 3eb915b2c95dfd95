"""Per-substep kinematic targets (``kinematic_interpolation="substep"``) against the frame-held v_k (CPU)."""

from __future__ import annotations

import numpy as np
import pytest
from blocks import lattice_block

from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions


def block(lower, size, spacing, E=1e5, nu=0.3) -> ParticleSet:
    """A lattice block of particles driven by kinematic field 0, no gravity."""
    return lattice_block(lower, size, spacing, E=E, nu=nu, gravity=0.0, field=0)


def rotation_about(center, axis: int, angle: float) -> np.ndarray:
    """4x4 rotation by ``angle`` [rad] about coordinate axis ``axis`` through ``center``."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(center) - R @ center
    return T


def track(mode: str, rig_targets, ps: ParticleSet, joint: np.ndarray, parents, heads, frames: int, bounds,
          substeps: int = 20, exact_kinematics: bool = True, method: str = "decoupled"):
    """Simulate ``frames`` frames; after every substep, the particles' mean distance [m] from the
    continuous motion ``rig_targets(t)`` (t in frames), shape (frames * substeps,); and max |F - I|."""
    n = len(ps)
    targets = np.stack([rig_targets(f) for f in range(frames + 1)]).astype(np.float32)
    rig = KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), joint[:, None], np.ones((n, 1), np.float32),
                       np.asarray(parents, np.int32), np.arange(n, dtype=np.int32), joint, targets, heads=heads)
    grid = GridSpec.from_bounds(*bounds, 0.025)
    opts = SolverOptions(method=method, frame_dt=0.02, substeps=substeps, gravity=(0.0, 0.0, 0.0), ground_y=-np.inf,
                         kinematic_interpolation=mode, exact_kinematics=exact_kinematics)
    solver = MPMSolver(ps, grid, opts, [rig], device="cpu")
    x0 = ps.positions.astype(np.float64)
    errors = []
    for f in range(frames):
        def after(i, f=f):
            T = rig_targets(f + (i + 1) / substeps)[joint]
            truth = np.einsum("pij,pj->pi", T[:, :3, :3], x0) + T[:, :3, 3]
            errors.append(np.linalg.norm(solver.positions() - truth, axis=1).mean())
        solver.advance_frame(on_substep=after)
    assert solver.escaped_count == 0
    return np.array(errors), float(np.abs(solver.deformation_gradients() - np.eye(3)).max())


def spinning_block(mode: str, **kw):
    """A 0.2 m block spun about its centre at 30 degrees per frame (no heads: the pivot defaults to the
    skin-weighted centroid, here the centre)."""
    ps = block([-0.1, 0.3, -0.1], [0.2, 0.2, 0.2], 0.025)
    center = np.array([0.0, 0.4, 0.0])
    motion = lambda t: rotation_about(center, 1, np.radians(30.0) * t)[None]  # noqa: E731
    return track(mode, motion, ps, np.zeros(len(ps), np.int32), [-1], None, frames=4,
                 bounds=([-0.3, 0.1, -0.3], [0.3, 0.7, 0.3]), **kw)


def kicking_leg(mode: str, **kw):
    """Thigh and shin (two joints, heads at hip and knee): the hip swings 25 deg/frame, the knee
    bends -30 deg/frame relative to the thigh, a kick-like motion whose shin sweeps a compound arc."""
    thigh = block([-0.04, 0.5, -0.04], [0.08, 0.3, 0.08], 0.02)
    shin = block([-0.04, 0.2, -0.04], [0.08, 0.3, 0.08], 0.02)
    ps = ParticleSet.concatenate([thigh, shin])
    joint = np.r_[np.zeros(len(thigh)), np.ones(len(shin))].astype(np.int32)
    hip, knee = np.array([0.0, 0.8, 0.0]), np.array([0.0, 0.5, 0.0])

    def motion(t):
        P = rotation_about(hip, 2, np.radians(25.0) * t)
        return np.stack([P, P @ rotation_about(knee, 2, np.radians(-30.0) * t)])

    return track(mode, motion, ps, joint, [-1, 0], np.stack([hip, knee]).astype(np.float32), frames=5,
                 bounds=([-0.8, 0.0, -0.2], [0.8, 1.4, 0.2]), **kw)


@pytest.mark.parametrize("scene", [spinning_block, kicking_leg], ids=["spinning_block", "kicking_leg"])
def test_substep_targets_follow_the_arc_within_a_frame_and_both_modes_track_at_frame_ends(scene):
    frame_err, frame_dev = scene("frame")
    sub_err, sub_dev = scene("substep")
    ends = slice(19, None, 20)  # the last substep of every frame
    print(f"{scene.__name__}: mid-frame path error frame-held {frame_err.max() * 1e3:.3f} mm (mean "
          f"{frame_err.mean() * 1e3:.3f}), per-substep {sub_err.max() * 1e3:.4f} mm; frame ends "
          f"{frame_err[ends].max() * 1e3:.4f} / {sub_err[ends].max() * 1e3:.4f} mm")
    # both reach the target pose at every frame's end, with F untouched (decoupled)
    assert frame_err[ends].max() < 1e-4 and sub_err[ends].max() < 1e-4
    assert frame_dev < 1e-3 and sub_dev < 1e-3
    # held v_k cuts the chord: millimetres inside the arc mid-frame; per-substep targets stay on it
    assert frame_err.max() > 2e-3
    assert sub_err.max() < 0.05 * frame_err.max()


def test_substep_targets_are_not_worse_with_the_reference_g2p():
    """Without exact kinematics the grid smooths the commanded motion; per-substep targets still help."""
    frame_err, _ = kicking_leg("frame", exact_kinematics=False)
    sub_err, _ = kicking_leg("substep", exact_kinematics=False)
    print(f"reference G2P: mean path error frame-held {frame_err.mean() * 1e3:.3f} mm, per-substep "
          f"{sub_err.mean() * 1e3:.3f} mm")
    assert sub_err.mean() < 0.75 * frame_err.mean()
    assert sub_err.max() <= frame_err.max() * 1.05


def test_kinematic_interpolation_is_validated():
    with pytest.raises(ValueError, match="kinematic_interpolation must be one of"):
        SolverOptions(kinematic_interpolation="linear")
