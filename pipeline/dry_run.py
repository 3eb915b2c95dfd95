"""Before a run: what it will cost (``--dry-run``), and the memory guard ``run`` applies.

``dry_run(cfg)`` prepares the scene (from the cache when it is there), reports the particles per kind,
the grid, the substeps per frame, the memory of the simulation (``sim.solver.solver_memory_bytes``, on
the simulation's device) and of the scene on the host, and estimates the run's time from a short timed
probe (a frame to compile, then ``probe_frames`` timed frames). ``check_memory`` stops a scene whose
simulation does not fit the device's free memory with the estimate and the keys that shrink it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .config import Config, ConfigError

__all__ = ["resolve_device", "free_memory_bytes", "check_memory", "dry_run", "format_dry_run"]

#: Keys that shrink the simulation's memory, as the guard names them.
SHRINK_KEYS = ("sim.dx_m (the grid's nodes scale as 1/dx^3)", "sim.domain_margin_m / sim.domain_upper_m (the box)",
               "avatar.num_gaussians (particles)")


def resolve_device(name: str) -> str:
    """``auto`` -> ``cuda`` when Warp sees a CUDA device, else ``cpu``; other names pass through."""
    import warp as wp

    if name == "auto":
        return "cuda" if wp.is_cuda_available() else "cpu"
    if name.startswith("cuda") and not wp.is_cuda_available():
        raise ValueError(f"sim.device: {name!r} requested but Warp sees no CUDA device; use cpu or auto")
    return name


def free_memory_bytes(device: str) -> int | None:
    """Free memory [bytes] of a Warp device: CUDA from the driver, the CPU from ``/proc/meminfo``
    (``MemAvailable``); None where it cannot be told."""
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        return int(d.free_memory)
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def check_memory(scene, options, device: str, free: int | None = None) -> int:
    """The simulation's memory [bytes] on ``device``; ``ConfigError`` (with the estimate, the free memory
    and ``SHRINK_KEYS``) when it exceeds the free memory (``free``: None = ``free_memory_bytes``)."""
    from sim.solver import solver_memory_bytes

    need = solver_memory_bytes(scene.particles, scene.grid, options, scene.rigs)
    free = free_memory_bytes(device) if free is None else free
    if free is not None and need > free:
        raise ConfigError(f"the simulation needs about {need / 1e9:.2f} GB on {device} ({len(scene.particles)} particles, "
                          f"grid {' x '.join(str(n) for n in scene.grid.shape)} nodes at {scene.grid.dx} m), "
                          f"{free / 1e9:.2f} GB are free; to shrink it change " + ", ".join(SHRINK_KEYS))
    return need


def _scene_bytes(scene) -> int:
    arrays = [getattr(scene.particles, f) for f in scene.particles.__dataclass_fields__]
    for r in scene.rigs:
        arrays += [getattr(r, f) for f in r.__dataclass_fields__]
    for g in scene.render_groups:
        arrays += [g.rest_covariances, g.sh, g.opacities, g.particle_index]
    return int(sum(a.nbytes for a in arrays if isinstance(a, np.ndarray)))


def dry_run(cfg: Config, cache_dir=None, probe_frames: int = 1) -> dict:
    """The report of ``--dry-run`` (see the module docstring); writes nothing but the scene cache."""
    from sim import MPMSolver, SolverOptions

    from .cache import prepare_scene_cached
    from .config import solver_options

    device = resolve_device(cfg.sim.device)
    t0 = time.perf_counter()
    scene, hit = prepare_scene_cached(cfg, cache_dir)
    scene_s = time.perf_counter() - t0
    options = SolverOptions(method=cfg.sim.method, **{**solver_options(cfg), "skip_idle": False})
    avatars = []
    for a in scene.avatars:
        rig = scene.rigs[a.rig]
        bones = len(rig.bone_particles)
        avatars.append({"name": a.name, "surface": a.num_surface, "bones": bones,
                        "interior": len(rig.driven_particles) - a.num_surface - bones})
    report = {
        "device": device, "scene_s": scene_s, "scene_cache_hit": hit, "particles": len(scene.particles),
        "avatars": avatars, "objects": [{"name": o.name, "particles": o.count} for o in scene.objects],
        "grid_shape": list(scene.grid.shape), "dx_m": scene.grid.dx, "frames": cfg.sim.frames,
        "memory_bytes": {"simulation": check_memory(scene, options, device), "scene_host": _scene_bytes(scene)},
        "free_bytes": free_memory_bytes(device),
    }
    solver = MPMSolver(scene.particles, scene.grid, options, scene.rigs, device=device)
    solver.advance_frame()  # compiles the kernels (and captures the graph on CUDA)
    t0 = time.perf_counter()
    substeps = 0
    for _ in range(probe_frames):
        substeps += solver.advance_frame()
    probe_s = time.perf_counter() - t0
    per_frame = substeps / probe_frames
    report.update(substeps_per_frame=per_frame, ms_per_substep=1000.0 * probe_s / max(substeps, 1),
                  estimated_sim_s=probe_s / probe_frames * cfg.sim.frames)
    return report


def format_dry_run(r: dict) -> str:
    """``dry_run``'s report as the lines ``--dry-run`` prints."""
    gb = 1e9
    lines = [f"device {r['device']}; {r['particles']} particles"]
    for a in r["avatars"]:
        lines.append(f"  avatar {a['name']}: {a['surface']} surface Gaussians, {a['interior']} interior, {a['bones']} bone")
    for o in r["objects"]:
        lines.append(f"  object {o['name']}: {o['particles']}")
    nodes = int(np.prod(r["grid_shape"]))
    lines.append(f"grid {' x '.join(str(n) for n in r['grid_shape'])} = {nodes} nodes at dx {r['dx_m']} m; "
                 f"{r['substeps_per_frame']:.0f} substeps per frame (probe, at the first frames)")
    free = r["free_bytes"]
    lines.append(f"memory: simulation {r['memory_bytes']['simulation'] / gb:.3f} GB on {r['device']}"
                 f"{f' ({free / gb:.1f} GB free)' if free is not None else ''}, scene {r['memory_bytes']['scene_host'] / gb:.3f} GB on the host")
    lines.append(f"time: {r['ms_per_substep']:.1f} ms per substep, about {r['estimated_sim_s']:.0f} s for {r['frames']} frames "
                 f"simulating every body every frame (sim.skip_idle saves what the scene does not need); "
                 f"scene {r['scene_s']:.1f} s{' (cache)' if r['scene_cache_hit'] else ''}")
    return "\n".join(lines)
