"""Constitutive models as Warp functions: Kirchhoff stress ``tau(F, mu, lam)`` [Pa] per material
code, and the von Mises return mapping (names and NumPy references in ``sim.materials``).

Functions only: they compile into the modules whose kernels call them.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

# Particle-material codes (dispatch integer per particle); names in ``sim.materials``.
MATERIAL_FIXED_COROTATED = 0
MATERIAL_NEO_HOOKEAN = 1
MATERIAL_LINEAR_COROTATED = 2
MATERIAL_VON_MISES = 3  # StVK-Hencky elasticity + von Mises plasticity (return mapping in G2P)
NUM_MATERIALS = 4


# Polar decomposition by Newton's iteration (``polar_rotation``): taken for F whose right Cauchy-Green
# tensor is within this Frobenius distance of I (principal stretches in ~[0.7, 1.22], det F > 0), where
# POLAR_ITERATIONS steps converge to float precision (a stretch s goes to (s + 1/s) / 2 per step:
# 0.7 -> 1.06 -> 1.002 -> 1 + 2e-6 -> 1 + 2e-12); any other F takes the SVD.
POLAR_NEAR = 0.5
POLAR_ITERATIONS = 4


@wp.func
def polar_rotation(F: wp.mat33) -> wp.mat33:
    """The rotation ``R`` of ``F = R S`` by Newton's iteration ``X <- (X + X^-T) / 2`` from ``X = F``,
    for the near-rigid ``F`` of ``near_rotation`` (no SVD: a few 3x3 inverses)."""
    X = F
    for _ in range(POLAR_ITERATIONS):
        X = 0.5 * (X + wp.transpose(wp.inverse(X)))
    return X


@wp.func
def near_rotation(F: wp.mat33) -> bool:
    """Whether ``F`` is close enough to a rotation for ``polar_rotation`` (see ``POLAR_NEAR``)."""
    E = wp.transpose(F) * F - wp.identity(n=3, dtype=float)
    return wp.determinant(F) > 0.0 and wp.ddot(E, E) < POLAR_NEAR * POLAR_NEAR


@wp.func
def fixed_corotated_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress ``tau = P F^T`` of the fixed-corotated model [Pa].

    ``tau = 2 mu (F - R) F^T + lam (J - 1) J I``. Near a rotation (``near_rotation``: most of a driven
    body, whose commanded motion leaves F near I) ``R`` comes from ``polar_rotation`` and the first
    term is symmetrised (it is symmetric at convergence); otherwise from the SVD, as
    ``2 mu U (S^2 - S) U^T + lam (J - 1) J I``. Warp's ``svd3`` keeps ``det U = det V = +1`` and lets
    the smallest singular value go negative for inverted ``F``; the formula stays finite there (it
    pushes the element back out of inversion).
    """
    if near_rotation(F):
        R = polar_rotation(F)
        A = (F - R) * wp.transpose(F)
        Jn = wp.determinant(F)
        return mu * (A + wp.transpose(A)) + wp.identity(n=3, dtype=float) * (lam * (Jn - 1.0) * Jn)
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    J = s[0] * s[1] * s[2]
    d = wp.mat33(s[0] * s[0] - s[0], 0.0, 0.0, 0.0, s[1] * s[1] - s[1], 0.0, 0.0, 0.0, s[2] * s[2] - s[2])
    return 2.0 * mu * (U * d * wp.transpose(U)) + wp.identity(n=3, dtype=float) * (lam * (J - 1.0) * J)


@wp.func
def neo_hookean_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress of compressible Neo-Hookean: ``mu (F F^T - I) + lam log(J) I`` [Pa].

    ``J`` is clamped to at least 1e-4, so inverted or collapsed elements get a large finite push
    back instead of NaN.
    """
    J = wp.max(wp.determinant(F), 1.0e-4)
    identity = wp.identity(n=3, dtype=float)
    return mu * (F * wp.transpose(F) - identity) + (lam * wp.log(J)) * identity


@wp.func
def linear_corotated_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress of corotated linear elasticity: ``P = 2 mu (F - R) + lam tr(R^T F - I) R``, ``tau = P F^T``.

    From the SVD ``F = U S V^T`` this is ``2 mu U (S^2 - S) U^T + lam (tr S - 3) U S U^T``: symmetric.
    """
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    d = wp.mat33(s[0] * s[0] - s[0], 0.0, 0.0, 0.0, s[1] * s[1] - s[1], 0.0, 0.0, 0.0, s[2] * s[2] - s[2])
    stretch = wp.mat33(s[0], 0.0, 0.0, 0.0, s[1], 0.0, 0.0, 0.0, s[2])
    return 2.0 * mu * (U * d * wp.transpose(U)) + (lam * (s[0] + s[1] + s[2] - 3.0)) * (U * stretch * wp.transpose(U))


@wp.func
def hencky_kirchhoff(F: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Kirchhoff stress of StVK on the Hencky strain: ``tau = U (2 mu eps + lam tr(eps) I) U^T`` [Pa].

    ``eps = log(S)`` from ``F = U S V^T``. As in PhysGaussian, the first Piola stress is evaluated at
    singular values clamped to at least 0.01, ``P = U diag(t_i / max(s_i, 0.01)) V^T`` with
    ``t = 2 mu eps + lam tr(eps)``, and ``tau = P F^T = U diag(t_i s_i / max(s_i, 0.01)) U^T``: the
    same as above for ``s_i >= 0.01``, and for an inverted ``F`` (Warp's ``svd3`` makes the smallest
    singular value negative) a finite stress of the sign that drives it back out of inversion (as
    fixed corotated does). Symmetric by construction.
    """
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    c = wp.vec3(wp.max(s[0], 0.01), wp.max(s[1], 0.01), wp.max(s[2], 0.01))
    e = wp.vec3(wp.log(c[0]), wp.log(c[1]), wp.log(c[2]))
    tr = lam * (e[0] + e[1] + e[2])
    d = wp.mat33((2.0 * mu * e[0] + tr) * s[0] / c[0], 0.0, 0.0, 0.0, (2.0 * mu * e[1] + tr) * s[1] / c[1], 0.0, 0.0,
                 0.0, (2.0 * mu * e[2] + tr) * s[2] / c[2])
    return U * d * wp.transpose(U)


@wp.func
def von_mises_return(F: wp.mat33, mu: float, yield_stress: float) -> wp.mat33:
    """Project an elastic trial ``F`` back onto the von Mises yield surface (Hencky strain).

    ``F = U S V^T``, ``eps = log|S|``, ``dev = eps - tr(eps) / 3``. If ``|dev| > yield_stress / (2 mu)``
    (i.e. the deviatoric Kirchhoff stress ``|2 mu dev|`` exceeds ``yield_stress``), ``dev`` is scaled
    back onto that radius, keeping ``tr(eps)`` (plastic flow is isochoric), and ``F = U exp(eps) V^T``
    (the signs of ``S`` kept, so an inverted element stays inverted and its stress pushes it back).
    Below yield, or with ``yield_stress <= 0`` or ``mu <= 0``, ``F`` is returned unchanged.
    """
    if yield_stress <= 0.0 or mu <= 0.0:
        return F
    U = wp.mat33()
    s = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, s, V)
    e = wp.vec3(wp.log(wp.max(wp.abs(s[0]), 1.0e-6)), wp.log(wp.max(wp.abs(s[1]), 1.0e-6)),
                wp.log(wp.max(wp.abs(s[2]), 1.0e-6)))
    mean = (e[0] + e[1] + e[2]) / 3.0
    dev = e - wp.vec3(mean, mean, mean)
    norm = wp.length(dev)
    radius = yield_stress / (2.0 * mu)
    if norm <= radius:
        return F
    e = wp.vec3(mean, mean, mean) + dev * (radius / norm)
    d = wp.mat33(wp.copysign(wp.exp(e[0]), s[0]), 0.0, 0.0, 0.0, wp.copysign(wp.exp(e[1]), s[1]), 0.0, 0.0, 0.0,
                 wp.copysign(wp.exp(e[2]), s[2]))
    return U * d * wp.transpose(V)


@wp.func
def kirchhoff_stress(F: wp.mat33, mu: float, lam: float, model: int) -> wp.mat33:
    """Kirchhoff stress of particle material ``model`` (``MATERIAL_*``); zero when ``mu = lam = 0``."""
    if mu == 0.0 and lam == 0.0:
        return wp.mat33()
    if model == MATERIAL_NEO_HOOKEAN:
        return neo_hookean_kirchhoff(F, mu, lam)
    if model == MATERIAL_LINEAR_COROTATED:
        return linear_corotated_kirchhoff(F, mu, lam)
    if model == MATERIAL_VON_MISES:
        return hencky_kirchhoff(F, mu, lam)
    return fixed_corotated_kirchhoff(F, mu, lam)
