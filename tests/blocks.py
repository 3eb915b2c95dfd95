"""Shared test scenes: lattice blocks of MPM particles, and a kinematically spun block."""

from __future__ import annotations

import numpy as np

from sim import GridSpec, KinematicRig, MPMSolver, ParticleSet, SolverOptions


def lattice_block(lower, size, spacing, *, density=1000.0, E=1e4, nu=0.3, gravity=1.0, field=-1,
                  contact=None, label=None, label_names=()) -> ParticleSet:
    """Particles at the cell centres of a ``spacing`` lattice filling the box ``lower`` + ``size`` [m]
    (at least one per axis), at rest, each of volume ``spacing**3``.

    Per-particle values are the same for all: ``density`` [kg/m^3], ``E`` [Pa], ``nu``, ``gravity``
    (gravity scale), ``field`` (kinematic field, -1 = undriven), ``contact`` (contact field, None =
    the solver's default), ``label`` (None = unlabelled) with ``label_names``.
    """
    counts = np.maximum(np.round(np.asarray(size) / spacing).astype(int), 1)
    idx = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), -1).reshape(-1, 3)
    x = (np.asarray(lower) + (idx + 0.5) * spacing).astype(np.float32)
    n = len(x)

    def full(value, dtype):
        return np.full(n, value, dtype)

    return ParticleSet(x, np.zeros((n, 3), np.float32), full(spacing**3, np.float32), full(density, np.float32),
                       full(E, np.float32), full(nu, np.float32), full(gravity, np.float32), full(field, np.int32),
                       contact_field=None if contact is None else full(contact, np.int32),
                       labels=None if label is None else full(label, np.int32), label_names=label_names)


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_about(center, R) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = center - R @ center
    return T


def spinning_block_solver(method: str, frames: int = 10, device="cpu", with_bones: bool = True, **options) -> MPMSolver:
    """A block driven kinematically through a rigid rotation of 90 degrees about its centre (no gravity);
    ``options``: more ``SolverOptions`` fields."""
    ps = lattice_block([-0.1, 0.3, -0.1], [0.2, 0.2, 0.2], 0.025, E=1e5, nu=0.3, gravity=0.0, field=0)
    center = np.array([0.0, 0.4, 0.0])
    frame_dt = 0.02
    angles = np.linspace(0, np.pi / 2, frames + 1)
    targets = np.stack([rotation_about(center, rotation_y(a))[None] for a in angles]).astype(np.float32)
    n = len(ps)
    bones = np.arange(n, dtype=np.int32) if with_bones else np.zeros(0, np.int32)
    rig = KinematicRig(np.arange(n, dtype=np.int32), ps.positions.copy(), np.zeros((n, 1), np.int32),
                       np.ones((n, 1), np.float32), np.array([-1], np.int32), bones, np.zeros(len(bones), np.int32),
                       targets)
    grid = GridSpec.from_bounds([-0.3, 0.0, -0.3], [0.3, 0.7, 0.3], 0.025)
    opts = SolverOptions(method=method, frame_dt=frame_dt, substeps=20, gravity=(0.0, 0.0, 0.0), **options)
    return MPMSolver(ps, grid, opts, [rig], device=device)
