"""Shared test scenes: lattice blocks of MPM particles."""

from __future__ import annotations

import numpy as np

from sim import ParticleSet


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
