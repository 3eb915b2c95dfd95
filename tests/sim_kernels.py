"""Test-only Warp kernels of the solver's constitutive functions (``sim._kernels.constitutive``)."""

from __future__ import annotations

import warp as wp

from sim._kernels.constitutive import kirchhoff_stress, von_mises_return

wp.set_module_options({"enable_backward": False})


@wp.kernel
def evaluate_stress(
    F: wp.array(dtype=wp.mat33),
    mu: float,
    lam: float,
    material: int,
    out: wp.array(dtype=wp.mat33),
):
    """Kirchhoff stress of ``material`` for each ``F`` (tests)."""
    i = wp.tid()
    out[i] = kirchhoff_stress(F[i], mu, lam, material)


@wp.kernel
def evaluate_return_mapping(
    F: wp.array(dtype=wp.mat33),
    mu: float,
    yield_stress: float,
    out: wp.array(dtype=wp.mat33),
):
    """``von_mises_return`` of each ``F`` (tests)."""
    i = wp.tid()
    out[i] = von_mises_return(F[i], mu, yield_stress)
