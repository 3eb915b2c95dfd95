"""Von Mises plasticity (Hencky strain) of the MPM solver: return mapping, stress, permanent set (CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import sim_kernels as K
import warp as wp
from blocks import lattice_block

from sim import GridSpec, MPMSolver, ParticleSet, SolverOptions
from sim._kernels import constitutive
from sim.materials import MATERIALS, material_codes, von_mises_return_numpy

E, NU = 1.0e4, 0.3
MU = E / (2 * (1 + NU))


def block(lower, size, spacing, density=1000.0, E=E, nu=NU) -> ParticleSet:
    """A lattice block of particles, no gravity, undriven."""
    return lattice_block(lower, size, spacing, density=density, E=E, nu=nu, gravity=0.0)


def uniaxial_yield(tau_y: float) -> float:
    """Elastic uniaxial log strain at which a tau_y block yields: |dev eps| = tau_y / (2 mu) with
    eps = e (1, -nu, -nu) gives e = tau_y / (sqrt(2/3) E)."""
    return tau_y / (np.sqrt(2.0 / 3.0) * E)


def stretched_block(yield_stress: float, rate: float, frames: int = 100, model: str = "von_mises"):
    """A free 0.1 m block (no gravity, no contact) launched with the isochoric stretching velocity
    ``rate * (-x/2, y, -z/2)`` about its centre (rate < 0 squashes it); inertia loads it, its stress
    stops and reverses it, nothing holds it afterwards. Returns the axial and lateral log strains
    ``log(std / std_0)`` of the particle positions per frame, and the solver."""
    ps = block([-0.05, 0.25, -0.05], [0.1, 0.1, 0.1], 0.0125)
    ps.material = material_codes(model, len(ps))
    ps.yield_stress[:] = yield_stress
    r = ps.positions - ps.positions.mean(0)
    ps.velocities[:] = rate * r * np.array([-0.5, 1.0, -0.5], np.float32)
    grid = GridSpec.from_bounds([-0.25, 0.0, -0.25], [0.25, 0.6, 0.25], 0.025)
    solver = MPMSolver(ps, grid, SolverOptions(frame_dt=0.004, gravity=(0.0, 0.0, 0.0)), device="cpu")
    sy0, sx0 = ps.positions[:, 1].std(), ps.positions[:, 0].std()
    axial, lateral = [], []
    for _ in range(frames):
        solver.advance_frame()
        x = solver.positions()
        axial.append(np.log(x[:, 1].std() / sy0))
        lateral.append(np.log(x[:, 0].std() / sx0))
    return np.array(axial), np.array(lateral), solver


def test_von_mises_is_registered_as_a_material():
    assert MATERIALS["von_mises"] == constitutive.MATERIAL_VON_MISES
    assert material_codes("von_mises", 3).tolist() == [constitutive.MATERIAL_VON_MISES] * 3


@pytest.mark.parametrize("rate", [10.0, -10.0], ids=["stretched", "squashed"])
def test_block_loaded_beyond_yield_keeps_the_strain_the_return_mapping_predicts(rate):
    tau_y = 400.0  # yields at ~4.9% uniaxial strain; the launch alone would reach ~10% elastically
    elastic, _, _ = stretched_block(0.0, rate)
    plastic, lateral, solver = stretched_block(tau_y, rate)
    late = slice(50, None)  # the last 0.2 s, several oscillation periods after the peak (~0.02 s in)
    peak = plastic.max() if rate > 0 else plastic.min()
    residual = plastic[late].mean()
    e_y = uniaxial_yield(tau_y)
    # perfect plasticity: the permanent strain is the peak strain less the elastic strain at yield
    predicted = peak - np.sign(rate) * e_y
    print(f"rate {rate}: peak {peak:.4f}, residual {residual:.4f} (predicted {predicted:.4f}), "
          f"lateral {lateral[late].mean():.4f}, elastic residual {elastic[late].mean():.4f}")
    assert abs(elastic[late].mean()) < 0.01  # the elastic block returns to its shape
    assert abs(residual) > 0.05  # the plastic one keeps a permanent set...
    assert np.sign(residual) == np.sign(rate)
    assert abs(residual / predicted - 1.0) < 0.2  # ... as large as the return mapping predicts
    # plastic flow is isochoric: the lateral set is minus half the axial one
    assert abs(lateral[late].mean() / residual + 0.5) < 0.1
    # the stored (elastic) F is back within the yield surface
    F = solver.deformation_gradients().astype(np.float64)
    eps = np.log(np.linalg.svd(F, compute_uv=False))
    dev = np.linalg.norm(eps - eps.mean(1, keepdims=True), axis=1)
    assert dev.max() <= tau_y / (2 * MU) * (1 + 1e-3)


def test_block_below_yield_moves_exactly_like_the_elastic_hencky_block():
    elastic, _, s_el = stretched_block(0.0, 10.0, frames=40)
    tau_y = 2000.0  # yield strain ~24%, the launch reaches ~10%
    strong, _, s_pl = stretched_block(tau_y, 10.0, frames=40)
    assert elastic.max() < uniaxial_yield(tau_y)
    # The return mapping never acted. On CPU the two runs are bit-identical; on CUDA the grid's atomic
    # sums add in a different order in every run, so positions agree only to float32 rounding.
    atol = 0.0 if wp.get_device(s_pl.device).is_cpu else 1e-6
    np.testing.assert_allclose(s_pl.positions(), s_el.positions(), rtol=0.0, atol=atol)
    np.testing.assert_allclose(s_pl.deformation_gradients(), s_el.deformation_gradients(), rtol=0.0,
                               atol=atol and 1e-5)
    assert elastic.max() > 0.08 and elastic[20:].min() < -0.03  # and the block did oscillate


def run_kernel(kernel, F: np.ndarray, *params) -> np.ndarray:
    F_wp = wp.array(F.astype(np.float32), dtype=wp.mat33, device="cpu")
    out = wp.zeros(len(F), dtype=wp.mat33, device="cpu")
    wp.launch(kernel, len(F), inputs=[F_wp, *params, out], device="cpu")
    return out.numpy().astype(np.float64)


def random_F(n: int = 64, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    F = np.eye(3) + 0.3 * rng.normal(size=(n, 3, 3))
    F[:16, :, 0] *= -1  # det F < 0
    F[16] = np.eye(3)
    F[17] = np.diag([1.0, 1.0, 0.0])  # collapsed
    F[18] = np.diag([1.3, 1.0, 1.0])  # beyond yield, diagonal
    return F


def test_return_mapping_matches_the_numpy_reference_and_lands_on_the_yield_surface():
    F = random_F()
    mu, tau_y = 3.0e4, 2.0e3
    out = run_kernel(K.evaluate_return_mapping, F, mu, tau_y)
    ref = von_mises_return_numpy(F, mu, tau_y)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, ref, atol=5e-4)
    radius = tau_y / (2 * mu)
    regular = np.abs(np.linalg.det(F)) > 1e-3
    s = np.linalg.svd(out[regular], compute_uv=False)
    eps = np.log(s)
    dev = np.linalg.norm(eps - eps.mean(1, keepdims=True), axis=1)
    s0 = np.linalg.svd(F[regular], compute_uv=False)
    eps0 = np.log(s0)
    dev0 = np.linalg.norm(eps0 - eps0.mean(1, keepdims=True), axis=1)
    yielded = dev0 > radius
    assert yielded.sum() > 40
    np.testing.assert_allclose(dev[yielded], radius, rtol=2e-3)  # projected onto the yield surface
    np.testing.assert_allclose(eps.sum(1), eps0.sum(1), atol=2e-4)  # volume (tr eps) kept
    np.testing.assert_allclose(np.sign(np.linalg.det(out[regular])), np.sign(np.linalg.det(F[regular])))
    # diagonal stretch: eps = (log 1.3, 0, 0) -> its deviator scaled to the radius
    e = np.log(1.3) * (np.array([1.0, 0.0, 0.0]) - 1.0 / 3.0)
    expected = np.exp(np.log(1.3) / 3.0 + e * radius / np.linalg.norm(e))
    np.testing.assert_allclose(np.diag(out[18]), expected, rtol=1e-4)
    # below yield (or no yield stress) F is untouched, bit for bit
    np.testing.assert_array_equal(run_kernel(K.evaluate_return_mapping, F, mu, 0.0), F.astype(np.float32))
    np.testing.assert_array_equal(out[16], np.eye(3))


def test_hencky_stress_is_finite_symmetric_and_zero_at_rest_even_for_inverted_F():
    F = random_F()
    tau = run_kernel(K.evaluate_stress, F, 3.0e4, 5.0e4, MATERIALS["von_mises"])
    assert np.all(np.isfinite(tau))
    np.testing.assert_allclose(tau, tau.transpose(0, 2, 1), atol=1e-7 * np.abs(tau).max())
    np.testing.assert_allclose(tau[16], 0.0, atol=0.3)
    # small strain: tau ~ 2 mu eps + lam tr(eps) I (linear elasticity)
    eps = np.diag([1e-3, -2e-3, 5e-4])
    small = run_kernel(K.evaluate_stress, (np.eye(3) + eps)[None], 3.0e4, 5.0e4, MATERIALS["von_mises"])[0]
    np.testing.assert_allclose(small, 2 * 3.0e4 * eps + 5.0e4 * np.trace(eps) * np.eye(3), rtol=0.01, atol=0.5)
    # an inverted element is pushed back out of inversion, with the sign fixed corotated uses: a
    # tension along the inverted axis contracts it through zero (a pressure would invert it further)
    inverted = np.diag([1.0, 1.0, -0.5])
    for name in ("von_mises", "fixed_corotated"):
        t = run_kernel(K.evaluate_stress, inverted[None], 3.0e4, 5.0e4, MATERIALS[name])[0]
        assert t[2, 2] > 0, name


def test_yield_stress_defaults_to_zero_and_is_validated():
    ps = block([0.0, 0.0, 0.0], [0.05, 0.05, 0.05], 0.025)
    assert ps.yield_stress.shape == (len(ps),) and not ps.yield_stress.any()
    both = ParticleSet.concatenate([ps, ps])
    assert both.yield_stress.shape == (2 * len(ps),)
    with pytest.raises(ValueError, match="yield_stress must be >= 0"):
        ParticleSet(*[getattr(ps, f) for f in ("positions", "velocities", "volumes", "densities", "youngs_modulus",
                                               "poisson_ratio", "gravity_scale", "kinematic_field")],
                    yield_stress=np.full(len(ps), -1.0, np.float32))
    with pytest.raises(ValueError, match=r"material codes must lie in \[0, 3\]"):
        ParticleSet(*[getattr(ps, f) for f in ("positions", "velocities", "volumes", "densities", "youngs_modulus",
                                               "poisson_ratio", "gravity_scale", "kinematic_field")],
                    material=np.full(len(ps), 4, np.int32))


def test_config_takes_von_mises_objects_and_regions_with_a_yield_stress():
    from pipeline.config import ConfigError, config_from_dict

    cfg = config_from_dict({"objects": [{"model": "von_mises", "yield_stress_pa": "1.5e3"}],
                            "material": {"model": "von_mises",
                                         "regions": {"torso": {"model": "von_mises", "yield_stress_pa": 200.0}}}})
    assert cfg.objects[0].yield_stress_pa == 1500.0 and cfg.material.model == "von_mises"
    with pytest.raises(ConfigError, match=r"objects\[0\]\.yield_stress_pa: must be >= 0, got -1"):
        config_from_dict({"objects": [{"model": "von_mises", "yield_stress_pa": -1.0}]})
    with pytest.raises(ConfigError, match=r"material\.regions\.torso\.yield_stress_pa: must be >= 0"):
        config_from_dict({"material": {"regions": {"torso": {"yield_stress_pa": -1.0}}}})
    with pytest.raises(ConfigError, match=r"objects\[0\]\.model: must be one of .*'von_mises', got 'plastic'"):
        config_from_dict({"objects": [{"model": "plastic"}]})
