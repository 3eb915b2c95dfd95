"""Simulation timing from a prepared scene (NumPy + Warp only: runs where anny/trimesh/plyfile are absent).

Timings synchronise the device only at region edges and report medians over repeated runs after
warm-up (kernel compilation and CUDA graph capture happen in the warm-up).
"""

from __future__ import annotations

import time
import numpy as np

__all__ = ["benchmark_simulation"]


def _median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1000.0) if samples else float("nan")


def benchmark_simulation(scene, *, method: str = "decoupled", device: str = "cpu", frames: int = 5,
                         warmup_frames: int = 1, substeps: int | None = None, regions: bool = True) -> dict:
    """Time the solver on ``scene`` (a ``pipeline.scene.Scene``).

    Args:
        scene: The prepared scene (e.g. from ``pipeline.scene.load_scene``).
        method: ``decoupled`` or ``basic``.
        device: Warp device name.
        frames: Timed frames (after ``warmup_frames``); at most the scene's frames minus the warm-up.
        warmup_frames: Untimed frames first (compilation, graph capture).
        substeps: Fixed substeps per frame, or None for the solver's automatic choice.
        regions: Also time P2G, grid update, G2P and grid clearing separately (synchronised per kernel,
            so their sum exceeds the graph-replayed substep).

    Returns:
        A dict of medians in milliseconds: ``ms_per_substep`` (whole substeps as run, graphs on CUDA),
        ``kinematic_ms_per_frame``, ``kinematic_ms_per_substep`` (amortised), ``regions_ms`` and sizes.
    """
    import warp as wp

    from sim import MPMSolver, SolverOptions

    total = warmup_frames + frames
    if total > scene.frames:
        raise ValueError(f"frames + warmup_frames must be <= the scene's {scene.frames} frames, got {total}")
    options = SolverOptions(method=method, frame_dt=scene.frame_dt, substeps=substeps)
    solver = MPMSolver(scene.particles, scene.grid, options, scene.rigs, device=device)
    dev = solver.device
    kin, sub, counts = [], [], []
    for f in range(total):
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        solver.begin_frame()
        wp.synchronize_device(dev)
        t1 = time.perf_counter()
        n = solver.choose_substeps()
        solver.run_substeps(n, scene.frame_dt / n)
        wp.synchronize_device(dev)
        t2 = time.perf_counter()
        solver.frame += 1
        if f >= warmup_frames:
            kin.append(t1 - t0)
            sub.append((t2 - t1) / n)
            counts.append(n)
    out = {
        "device": str(dev), "method": method, "particles": solver.num_particles, "grid": list(scene.grid.shape),
        "kinematic_fields": solver.num_fields, "frames": frames, "substeps_per_frame": counts,
        "ms_per_substep": _median_ms(sub), "kinematic_ms_per_frame": _median_ms(kin),
        "kinematic_ms_per_substep": _median_ms(kin) / max(float(np.median(counts)), 1.0),
    }
    if regions:
        out["regions_ms"] = _time_regions(solver, scene.frame_dt / max(counts[-1], 1), repeats=10)
    return out


def _time_regions(solver, dt: float, repeats: int) -> dict:
    """Median time of each substep region, synchronised around each one."""
    import warp as wp

    regions = {"clear": solver.clear_grids, "p2g": lambda: solver.particles_to_grid(dt),
               "grid_update": solver.update_grid, "g2p": lambda: solver.grid_to_particles(dt)}
    times: dict[str, list[float]] = {k: [] for k in regions}
    for _ in range(repeats):
        for name, fn in regions.items():
            wp.synchronize_device(solver.device)
            t = time.perf_counter()
            fn()
            wp.synchronize_device(solver.device)
            times[name].append(time.perf_counter() - t)
    return {k: _median_ms(v) for k, v in times.items()}
