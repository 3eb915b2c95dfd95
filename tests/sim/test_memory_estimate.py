"""``sim.solver.solver_memory_bytes``: the estimate made from the sizes alone is within a few per cent of
what the solver allocates (every Warp array it and its parts hold)."""

from __future__ import annotations

import pytest
import warp as wp
from test_skip_idle import _scene_parts

from sim import MPMSolver
from sim.solver import solver_memory_bytes


def _allocated_bytes(solver: MPMSolver) -> int:
    seen: set[int] = set()

    def walk(obj, depth: int) -> int:
        total = 0
        for value in vars(obj).values():
            if isinstance(value, wp.array):
                if id(value) not in seen:
                    seen.add(id(value))
                    total += value.capacity
            elif depth < 3 and hasattr(value, "__dict__") and type(value).__module__.startswith("sim"):
                total += walk(value, depth + 1)
        return total

    return walk(solver, 0)


@pytest.mark.parametrize("skip_idle,method", [(True, "decoupled"), (False, "decoupled"), (False, "basic")])
def test_the_estimate_is_what_the_solver_allocates(skip_idle, method):
    (ps, grid, opts, rigs), _ = _scene_parts(skip_idle, frames=30, method=method)
    solver = MPMSolver(ps, grid, opts, rigs, device="cpu")
    actual, estimate = _allocated_bytes(solver), solver_memory_bytes(ps, grid, opts, rigs)
    assert abs(estimate - actual) <= 0.05 * actual, (estimate, actual)
