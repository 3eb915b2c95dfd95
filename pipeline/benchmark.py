"""Simulation and rendering timings from prepared scenes (NumPy + Warp only: runs where anny,
trimesh, plyfile and YAML are absent).

Timings synchronise the device only at region edges and report medians over repeated runs after
warm-up (kernel compilation and CUDA graph capture happen in the warm-up).

Two entry points:

* ``benchmark_simulation``: one method on one scene (ms per substep, kinematic update, regions).
* ``benchmark_table3``: the evaluation's Table 3, one row per avatar count: the plain (basic) and
  the decoupled substep, kinematic velocity and kinematic-grid costs, P2G / G2P / grid update,
  Kabsch, rendering and peak memory. Scenes of N side-by-side copies of a config's scene are made
  on a machine with the asset libraries by ``prepare_copies`` (one ``.npz`` per N plus a small
  ``.bench.json`` with the config's solver options and camera), then timed anywhere from those files.
"""

from __future__ import annotations

import copy
import gc
import json
import logging
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ._io import write_atomic

__all__ = [
    "benchmark_simulation", "benchmark_table3", "prepare_copies", "copies_config", "load_bench_scene",
    "save_bench_settings", "bench_settings", "compress_npz", "settings_path", "scene_paths", "parse_counts",
    "auto_gap", "table3_markdown", "write_table3", "TABLE3_COLUMNS", "TABLE3_NOTES", "PLAIN_REFERENCE",
    "plain_reference", "compare_with_plain", "cell_ordered",
]

log = logging.getLogger(__name__)

_SETTINGS_FORMAT = 1


def _median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1000.0) if samples else float("nan")


def _sync(device) -> None:
    import warp as wp

    wp.synchronize_device(device)


# ------------------------------------------------------------------------------------ solver runs


def _make_solver(scene, method: str, device, options: dict | None = None, substeps: int | None = None):
    """``MPMSolver`` on ``scene`` with ``SolverOptions(method, **options)`` (options: keyword
    arguments as ``pipeline.config.solver_options``; None = the defaults)."""
    import dataclasses

    from sim import MPMSolver, SolverOptions

    known = {f.name for f in dataclasses.fields(SolverOptions)}
    kwargs = {k: v for k, v in (options or {}).items() if k in known}
    if len(kwargs) < len(options or {}):  # settings written by a newer solver: run without what this one lacks
        log.warning("solver options not known to this solver, ignored: %s", sorted(set(options) - known))
    kwargs["frame_dt"] = scene.frame_dt
    if "gravity" in kwargs:
        kwargs["gravity"] = tuple(kwargs["gravity"])
    if substeps is not None:
        kwargs["substeps"] = substeps
    kwargs["skip_idle"] = False  # timings are of the substep with every body in it
    return MPMSolver(scene.particles, scene.grid, SolverOptions(method=method, **kwargs), scene.rigs, device=device)


def _time_frames(solver, scene, frames: int, warmup_frames: int) -> dict:
    """Run ``warmup_frames + frames`` frames; per timed frame the kinematic update (``begin_frame``,
    which synchronises) and the substeps (graph-replayed on CUDA), each between device syncs.
    The health record is checked after every frame, outside the timed regions."""
    total = warmup_frames + frames
    if total > scene.frames:
        raise ValueError(f"frames + warmup_frames must be <= the scene's {scene.frames} frames, got {total}")
    dev = solver.device
    kin, sub, counts = [], [], []
    for f in range(total):
        solver.reset_health()
        _sync(dev)
        t0 = time.perf_counter()
        solver.begin_frame()
        _sync(dev)
        t1 = time.perf_counter()
        n = solver.choose_substeps()
        t1b = time.perf_counter()  # choose_substeps reads the max speed back (a host sync): not a substep cost
        solver.run_substeps(n, scene.frame_dt / n)
        _sync(dev)
        t2 = time.perf_counter()
        solver.complete_frame(n)
        if f >= warmup_frames:
            kin.append(t1 - t0)
            sub.append((t2 - t1b) / n)
            counts.append(n)
    return {"kinematic_s": kin, "substep_s": sub, "substeps": counts}


def _time_regions(solver, dt: float, repeats: int, ablate: bool = False) -> dict:
    """Median time [ms] of each substep region (clear, P2G, grid update, G2P, and the per-substep
    kinematic velocity with ``kinematic_interpolation="substep"``), synchronised around each one;
    the regions run in substep order so the state stays a valid simulation state.

    With ``ablate``, every repeat also runs the same substep without the kinematic grids
    (``MPMSolver.without_kinematic_grids``); returns ``{"with": ..., "without": ...}`` then.
    """
    dev = solver.device

    def run(times: dict) -> None:
        for name, fn in solver.substep_regions(dt).items():
            _sync(dev)
            t = time.perf_counter()
            fn()
            _sync(dev)
            times.setdefault(name, []).append(time.perf_counter() - t)

    with_k: dict[str, list[float]] = {}
    without_k: dict[str, list[float]] = {}
    for _ in range(repeats):
        run(with_k)
        if ablate:
            with solver.without_kinematic_grids():
                run(without_k)
    medians = {k: _median_ms(v) for k, v in with_k.items()}
    if not ablate:
        return medians
    return {"with": medians, "without": {k: _median_ms(v) for k, v in without_k.items()}}


def _kernel_times(solver, dt: float, substeps: int = 10) -> dict | None:
    """CUDA: the GPU time [ms] per substep of each kernel (and memset / copy) of ``substeps`` substeps launched
    one by one (no graph), each timed by CUDA events (``wp.timing_begin``), so launch gaps are left out; the
    sum is what the substep's kernels cost. None on the CPU."""
    import warp as wp

    if not solver.device.is_cuda:
        return None
    wp.synchronize_device(solver.device)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    for i in range(substeps):
        solver.substep(dt, i, substeps)
    wp.synchronize_device(solver.device)
    per_kernel: dict[str, float] = {}
    for r in wp.timing_end():
        per_kernel[r.name] = per_kernel.get(r.name, 0.0) + r.elapsed / substeps
    return dict(sorted(per_kernel.items(), key=lambda kv: -kv[1]))


def benchmark_simulation(scene, *, method: str = "decoupled", device: str = "cpu", frames: int = 5,
                         warmup_frames: int = 1, substeps: int | None = None, regions: bool = True,
                         options: dict | None = None, kernel_times: bool = False) -> dict:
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
        options: Further ``SolverOptions`` keyword arguments (as ``pipeline.config.solver_options``, e.g.
            from a scene's ``.bench.json``); None = the defaults.
        kernel_times: Also the GPU time of each kernel per substep (``kernel_ms``, CUDA only; ``_kernel_times``).

    Returns:
        A dict of medians in milliseconds: ``ms_per_substep`` (whole substeps as run, graphs on CUDA),
        ``kinematic_ms_per_frame``, ``kinematic_ms_per_substep`` (amortised), ``regions_ms`` and sizes.
    """
    solver = _make_solver(scene, method, device, options, substeps)
    t = _time_frames(solver, scene, frames, warmup_frames)
    counts = t["substeps"]
    out = {
        "device": str(solver.device), "method": method, "particles": solver.num_particles,
        "grid": list(scene.grid.shape), "kinematic_fields": solver.num_fields, "frames": frames,
        "substeps_per_frame": counts, "ms_per_substep": _median_ms(t["substep_s"]),
        "kinematic_ms_per_frame": _median_ms(t["kinematic_s"]),
        "kinematic_ms_per_substep": _median_ms(t["kinematic_s"]) / max(float(np.median(counts)), 1.0),
    }
    if regions:
        out["regions_ms"] = _time_regions(solver, scene.frame_dt / max(counts[-1], 1), repeats=10)
    if kernel_times:
        out["kernel_ms"] = _kernel_times(solver, scene.frame_dt / max(counts[-1], 1))
    return out


# ------------------------------------------------------------------------------------ the plain reference

#: The unoptimised dense-grid MLS-MPM (with a kinematic grid) that speed goals are measured against, beside
#: the project's checkout (``../shared/bench``). It is run, never imported.
PLAIN_REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "bench" / "plain_dense_mpm.py"
_PLAIN_LINE = re.compile(r"N=\s*(\d+) grid=(\d+)\^3 decoupled=(\d) graph=(True|False): ([0-9.]+) ms/step finite=(True|False)")


def plain_reference(particles: int, grid_nodes: int, device: str, reference: str | os.PathLike = PLAIN_REFERENCE,
                    timeout_s: float = 900.0) -> dict:
    """Time the plain reference (``python REFERENCE DEVICE N GRID``, a subprocess) on ``particles`` in a box
    on a ``grid_nodes``^3 dense grid.

    Returns:
        ``{"ms_per_substep": decoupled (CUDA graph where available), "basic_ms_per_substep", "particles",
        "grid_nodes", "finite", "reference"}``.

    Raises:
        FileNotFoundError: no reference file; RuntimeError: it failed or printed no timing.
    """
    path = Path(reference)
    if not path.is_file():
        raise FileNotFoundError(f"plain reference {path} not found (pass --plain-reference PATH)")
    cmd = [sys.executable, str(path), str(device), str(int(particles)), str(int(grid_nodes))]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    rows = [m.groups() for m in _PLAIN_LINE.finditer(proc.stdout)]
    if proc.returncode != 0 or not rows:
        raise RuntimeError(f"plain reference {path} failed (exit {proc.returncode}): {(proc.stderr or proc.stdout)[-2000:]}")
    best = {}
    for _, _, dec, graph, ms, finite in rows:  # the graph-replayed row where there is one
        key = int(dec)
        if key not in best or graph == "True":
            best[key] = (float(ms), finite == "True")
    return {"ms_per_substep": best[1][0], "basic_ms_per_substep": best.get(0, (float("nan"),))[0],
            "finite": all(f for _, f in best.values()), "particles": int(particles), "grid_nodes": int(grid_nodes),
            "reference": str(path)}


def compare_with_plain(scene, *, device: str = "cpu", rounds: int = 2, reference: str | os.PathLike = PLAIN_REFERENCE,
                       **bench_kwargs) -> dict:
    """``benchmark_simulation`` and the plain reference on the same particle count and node count (a cube of
    ``ceil(cbrt(nodes))``), alternately for ``rounds`` rounds (so a machine's drift hits both alike).

    Returns:
        The first round's ``benchmark_simulation`` result plus ``plain``: per round ours and the reference's
        ms per substep, their ratio (reference / ours), the median ratio (``speedup``) and the ratio of the
        fastest rounds (``speedup_of_best``: on a machine whose speed drifts, the least disturbed of each).
    """
    if not Path(reference).is_file():  # before minutes of timing ours
        raise FileNotFoundError(f"plain reference {reference} not found (pass --plain-reference PATH)")
    nodes = int(np.prod(scene.grid.shape))
    cube = int(math.ceil(round(nodes ** (1.0 / 3.0), 6)))
    first, pairs = None, []
    for r in range(max(1, int(rounds))):
        ours = benchmark_simulation(scene, device=device, regions=(r == 0), **bench_kwargs)
        first = first or ours
        ref = plain_reference(len(scene.particles), cube, device, reference)
        pairs.append({"ours_ms": ours["ms_per_substep"], "plain_ms": ref["ms_per_substep"],
                      "plain_basic_ms": ref["basic_ms_per_substep"], "speedup": ref["ms_per_substep"] / ours["ms_per_substep"]})
        log.info("round %d: ours %.3f ms, plain %.3f ms per substep (%.2fx)", r, ours["ms_per_substep"],
                 ref["ms_per_substep"], pairs[-1]["speedup"])
    best = min(p["plain_ms"] for p in pairs) / min(p["ours_ms"] for p in pairs)
    return {**first, "plain": {"grid_nodes": cube, "particles": len(scene.particles), "rounds": pairs,
                               "speedup": float(np.median([p["speedup"] for p in pairs])), "speedup_of_best": best,
                               "reference": str(reference)}}


# ------------------------------------------------------------------------------------ Kabsch, render, memory


def _time_kabsch(solver, repeats: int) -> float:
    """Median time [ms] of ``MPMSolver.estimate_bones`` (Kabsch for every joint of every avatar) on
    the current state, synchronised around each call; NaN without rigs."""
    if solver.num_rigs == 0:
        return float("nan")
    times = []
    for _ in range(repeats + 1):  # the first call is a warm-up
        _sync(solver.device)
        t = time.perf_counter()
        solver.estimate_bones()
        _sync(solver.device)
        times.append(time.perf_counter() - t)
    return _median_ms(times[1:])


def _camera_to_dict(camera) -> dict:
    return dict(width=camera.width, height=camera.height, fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy,
                world_to_camera=np.asarray(camera.world_to_camera, np.float64).tolist())


def _camera_from_dict(d: dict):
    from render import Camera

    return Camera(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                  np.asarray(d["world_to_camera"], np.float32))


def _render_camera(scene, render: dict, width: int | None, height: int | None):
    """The benchmark camera: the stored one (``render["camera"]``) unless another size is asked
    for, else the automatic static camera framing the scene at the stored or given size."""
    w = width or render.get("width", 512)
    h = height or render.get("height", 512)
    cam = render.get("camera")
    if cam is not None and int(cam["width"]) == w and int(cam["height"]) == h:
        return _camera_from_dict(cam)
    from render import auto_camera

    points = scene.camera_points if len(scene.camera_points) else scene.particles.positions
    return auto_camera(points, w, h, render.get("fov_deg", 40.0))


def _time_render(scene, solver, camera, background, repeats: int) -> dict:
    """Median per-frame rendering time [ms] of the scene's render groups on the solver's state, as
    ``pipeline.run`` renders a frame (without the ground): positions to the host and deformed
    Gaussians (``GaussianDeformer``), SH colours on the device in each Gaussian's rotation
    (``render.colors_from_sh_device``), ``render.rasterize`` (to host images).
    One warm-up frame first (kernel compilation)."""
    from render import colors_from_sh_device, rasterize

    from .deform import GaussianDeformer

    deformer = GaussianDeformer(scene, solver)
    dev = solver.device
    parts: dict[str, list[float]] = {"deform_ms": [], "colors_ms": [], "rasterize_ms": [], "total_ms": []}
    stages: list[dict] = []
    out = None
    for i in range(repeats + 1):
        _sync(dev)
        t0 = time.perf_counter()
        g = deformer(solver.positions())
        rot = g.rotations if g.sh.shape[1] > 1 else None
        _sync(dev)
        t1 = time.perf_counter()
        colors = colors_from_sh_device(g.device_sh, g.device_means, camera.position, rot)
        _sync(dev)
        t2 = time.perf_counter()
        out = rasterize(g.device_means, g.covariances, colors, g.device_opacities, camera, background, device=dev)
        _sync(dev)
        t3 = time.perf_counter()
        if i > 0:
            for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                parts[k].append(v)
    for _ in range(max(1, repeats // 2)):  # the rasterizer's own stage split (synchronised per stage)
        stages.append({})
        rasterize(g.device_means, g.covariances, colors, g.device_opacities, camera, background, device=dev,
                  stats=stages[-1])
    return {
        **{k: _median_ms(v) for k, v in parts.items()},
        "rasterize_stages_ms": {k: float(np.median([s[k] for s in stages])) for k in stages[0]},
        "gaussians": int(len(g.means)), "num_rendered": int(out.num_rendered),
        "num_intersections": int(out.num_intersections), "size": [camera.width, camera.height],
    }


def _memory(device) -> dict:
    """Memory figures [MiB]: on CUDA Warp's memory-pool high-water mark (process lifetime) and the
    pool's current use, else the card's used memory; on CPU the process's peak and current RSS."""
    import warp as wp

    mib = float(2**20)
    if device.is_cuda:
        if wp.is_mempool_enabled(device):
            return {"peak_mb": wp.get_mempool_used_mem_high(device) / mib,
                    "in_use_mb": wp.get_mempool_used_mem_current(device) / mib,
                    "source": "warp mempool high-water mark (process lifetime), current pool use"}
        return {"peak_mb": float("nan"), "in_use_mb": (device.total_memory - device.free_memory) / mib,
                "source": "no memory pool: card total minus free memory (all processes)"}
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0  # KiB on Linux
    try:
        with open("/proc/self/statm") as f:
            current = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        current = float("nan")
    return {"peak_mb": peak / mib, "in_use_mb": current / mib, "source": "process peak RSS (ru_maxrss), current RSS"}


# ------------------------------------------------------------------------------------ Table 3


def _table3_row(scene, settings: dict, *, device, frames: int, warmup_frames: int, method: str, repeats: int,
                render: bool, width: int | None, height: int | None) -> dict:
    """One Table 3 row: see ``benchmark_table3``."""
    options = settings.get("solver_options")
    row: dict = {"scene_avatars": len(scene.avatars), "particles": len(scene.particles),
                 "avatar_particles": int(sum(len(r.driven_particles) for r in scene.rigs)),
                 "grid": list(scene.grid.shape), "grid_nodes": scene.grid.num_nodes, "dx_m": scene.grid.dx}
    runs, regions, keep = {}, {}, None
    for m in ("basic", "decoupled"):
        solver = _make_solver(scene, m, device, options)
        t = _time_frames(solver, scene, frames, warmup_frames)
        dt = scene.frame_dt / max(t["substeps"][-1], 1)
        regions[m] = _time_regions(solver, dt, repeats, ablate=(m == "decoupled"))
        runs[m] = t
        row.setdefault("kinematic_fields", {})[m] = solver.num_fields
        row["contact_fields"] = solver.num_bodies
        if m == method:
            keep = solver
        else:
            del solver
            gc.collect()
    dev = keep.device
    dec = runs["decoupled"]
    n_sub = float(np.median(dec["substeps"]))
    with_k, without_k = regions["decoupled"]["with"], regions["decoupled"]["without"]
    kin_frame = _median_ms(dec["kinematic_s"])
    row.update({
        "device": str(dev), "solver_options": options, "substeps_per_frame": dec["substeps"],
        "basic_substeps_per_frame": runs["basic"]["substeps"],
        "basic_ms_per_substep": _median_ms(runs["basic"]["substep_s"]),
        "decoupled_ms_per_substep": _median_ms(dec["substep_s"]),
        "kinematic_velocity_ms_per_frame": kin_frame,
        "kinematic_velocity_ms_per_substep": kin_frame / max(n_sub, 1.0) + with_k.get("kinematic_substep", 0.0),
        "kinematic_grid_ms_per_substep": sum(with_k[k] - without_k[k] for k in ("clear", "p2g", "grid_update", "g2p")),
        "kinematic_grid_regions_ms": {k: with_k[k] - without_k[k] for k in ("clear", "p2g", "grid_update", "g2p")},
    })
    row["decoupled_minus_basic_ms_per_substep"] = row["decoupled_ms_per_substep"] - row["basic_ms_per_substep"]
    row["decoupled_over_basic"] = row["decoupled_ms_per_substep"] / row["basic_ms_per_substep"]
    shown = with_k if method == "decoupled" else regions["basic"]
    row.update({"p2g_ms": shown["p2g"], "g2p_ms": shown["g2p"], "grid_update_ms": shown["grid_update"],
                "clear_ms": shown["clear"]})
    row["regions_ms"] = {"basic": regions["basic"], "decoupled": with_k, "decoupled_without_kinematic_grids": without_k}
    row["kabsch_ms"] = _time_kabsch(keep, repeats)
    if render and scene.render_groups:
        r = settings.get("render", {})
        camera = _render_camera(scene, r, width, height)
        row["render"] = _time_render(scene, keep, camera, r.get("background", (1.0, 1.0, 1.0)), repeats)
        row["render_ms_per_frame"] = row["render"]["total_ms"]
    else:
        row["render_ms_per_frame"] = float("nan")
    row["memory"] = _memory(dev)
    row["peak_memory_mb"] = row["memory"]["peak_mb"]
    del keep
    gc.collect()
    return row


def benchmark_table3(scenes: dict, *, device: str = "cpu", frames: int = 3, warmup_frames: int = 1,
                     method: str = "decoupled", repeats: int = 10, render: bool = True, width: int | None = None,
                     height: int | None = None) -> dict:
    """Table 3: per avatar count, what a substep and a frame cost.

    Per scene: the basic and the decoupled solver each run ``warmup_frames + frames`` frames from
    the start (ms per substep: the frame's substeps, CUDA-graph-replayed on CUDA, over their count;
    median over the timed frames). Then, on the decoupled solver's state, each substep region is
    timed ``repeats`` times with and without its kinematic grids (``_without_kinematic_grids``):
    the kinematic grid work is the sum over clear, P2G, grid update and G2P of the differences.
    The kinematic velocity is the decoupled run's ``begin_frame`` (Kabsch, next pose, LBS, v_k; one
    per frame) and, amortised, that over the frame's substeps (plus the per-substep interpolation
    with ``kinematic_interpolation="substep"``). P2G / G2P / grid update / Kabsch / rendering come
    from the ``method`` solver; Kabsch is ``MPMSolver.estimate_bones`` alone. Rendering: one frame of
    the scene's render groups as ``pipeline.run`` renders it (no ground). Every region is
    synchronised at its edges only; medians after warm-up.

    Args:
        scenes: ``{avatar count: (Scene, settings)}`` (settings: a ``.bench.json`` dict or ``{}``).
        device: Warp device name.
        frames, warmup_frames: Timed and untimed frames per method.
        method: Whose regions, Kabsch and rendering are reported: ``decoupled`` or ``basic``.
        repeats: Repetitions of each region, Kabsch and render timing.
        render: Time rendering too.
        width, height: Image size [px]; None = the config's (``settings["render"]``), else 512.

    Returns:
        ``{"device", "warp", "frames", "warmup_frames", "method", "repeats", "rows": [...], "notes"}``;
        counts run in ascending order, so the process-lifetime memory peak of each row covers the
        smaller scenes before it (which have smaller peaks).
    """
    import warp as wp

    if method not in ("decoupled", "basic"):
        raise ValueError(f"method must be 'decoupled' or 'basic', got {method!r}")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    rows = []
    for n in sorted(scenes):
        scene, settings = scenes[n]
        log.info("table 3: %d avatar(s), %d particles, grid %s", n, len(scene.particles), scene.grid.shape)
        row = {"avatars": n, **_table3_row(scene, settings, device=device, frames=frames, warmup_frames=warmup_frames,
                                           method=method, repeats=repeats, render=render, width=width, height=height)}
        rows.append(row)
    return {
        "device": rows[0]["device"] if rows else str(device), "warp": wp.__version__, "frames": frames,
        "warmup_frames": warmup_frames, "method": method, "repeats": repeats, "rows": rows, "notes": TABLE3_NOTES,
    }


TABLE3_NOTES = {
    "basic / decoupled ms per substep": "whole substeps of the frame (CUDA graph replay on CUDA) over their count, "
                                        "median over the timed frames; each method in its own solver from frame 0",
    "kinematic velocity": "decoupled solver's begin_frame (Kabsch, next pose, LBS, v_k), synchronised; per substep = "
                          "per frame / substeps per frame (+ the per-substep interpolation if enabled)",
    "kinematic grid": "sum over clear, P2G, grid update, G2P of (region time) - (same region, same solver and state, "
                      "kinematic grids switched off: kinematic_field = -1, no fields), each synchronised at its edges",
    "P2G / G2P / grid update": "each region alone, synchronised at its edges, median of the repeats",
    "Kabsch": "MPMSolver.estimate_bones alone (bone sums, covariances, per-joint SVD), synchronised",
    "render": "positions to host + GaussianDeformer + SH colours on the device + render.rasterize to host images, "
              "no ground",
    "peak memory": "CUDA: Warp mempool high-water mark of the process; CPU: peak RSS of the process",
}


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    v = float(v)
    a = abs(v)
    return f"{v:.0f}" if a >= 100 else f"{v:.1f}" if a >= 10 else f"{v:.2f}" if a >= 1 else f"{v:.3f}"


TABLE3_COLUMNS = [
    "avatars", "particles", "grid", "substeps / frame", "basic ms / substep", "decoupled ms / substep",
    "kin. velocity ms / frame", "kin. velocity ms / substep", "kin. grid ms / substep", "P2G ms", "G2P ms",
    "grid update ms", "Kabsch ms", "render ms / frame", "peak memory MiB",
]


def table3_markdown(result: dict) -> str:
    """Table 3 as Markdown: one row per avatar count (columns ``TABLE3_COLUMNS``), then how each is derived."""
    lines = [f"# Table 3: cost per substep and per frame ({result['device']}, Warp {result['warp']})", "",
             f"{result['frames']} timed frames after {result['warmup_frames']} warm-up per method; regions, Kabsch "
             f"and rendering: median of {result['repeats']} repeats on the {result['method']} solver.", "",
             "| " + " | ".join(TABLE3_COLUMNS) + " |", "|" + "---|" * len(TABLE3_COLUMNS)]
    for r in result["rows"]:
        cells = [str(r["avatars"]), f"{r['particles']:,}", "x".join(str(s) for s in r["grid"]),
                 _fmt(float(np.median(r["substeps_per_frame"]))), _fmt(r["basic_ms_per_substep"]),
                 _fmt(r["decoupled_ms_per_substep"]), _fmt(r["kinematic_velocity_ms_per_frame"]),
                 _fmt(r["kinematic_velocity_ms_per_substep"]), _fmt(r["kinematic_grid_ms_per_substep"]),
                 _fmt(r["p2g_ms"]), _fmt(r["g2p_ms"]), _fmt(r["grid_update_ms"]), _fmt(r["kabsch_ms"]),
                 _fmt(r["render_ms_per_frame"]), _fmt(r["peak_memory_mb"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for r in result["rows"]:
        render = r.get("render")
        extra = (f"; render {render['gaussians']:,} Gaussians at {render['size'][0]}x{render['size'][1]}"
                 if render else "")
        lines.append(f"- {r['avatars']} avatar(s): decoupled / basic = {_fmt(r['decoupled_over_basic'])}x, "
                     f"decoupled - basic = {_fmt(r['decoupled_minus_basic_ms_per_substep'])} ms / substep{extra}.")
    lines.append("")
    lines += [f"- {k}: {v}." for k, v in result["notes"].items()]
    return "\n".join(lines) + "\n"


def _strict_json(value):
    """``value`` with every non-finite float replaced by None (so the JSON is standard)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict_json(v) for v in value]
    return value


def write_table3(result: dict, out_dir: str | os.PathLike) -> list[Path]:
    """Write ``table3.md`` and ``table3.json`` (non-finite numbers as null) into ``out_dir`` (atomically), and
    ``table3.png`` (``pipeline.plots.plot_table3``: the substep's regions stacked) when matplotlib is there
    (the ``plots`` extra; else logged)."""
    from .plots import matplotlib_missing, plot_table3

    out = Path(out_dir)
    paths = [out / "table3.md", out / "table3.json"]
    write_atomic(paths[0], table3_markdown(result))
    write_atomic(paths[1], json.dumps(_strict_json(result), indent=2, allow_nan=False))
    missing = matplotlib_missing("table3.png")
    if missing:
        log.info(missing)
    else:
        paths.append(plot_table3(result, out / "table3.png"))
    return paths


# ------------------------------------------------------------------------------------ scene files


def settings_path(scene_path: str | os.PathLike) -> Path:
    """The ``.bench.json`` next to a scene ``.npz``: ``scene.npz`` -> ``scene.bench.json``."""
    return Path(scene_path).with_suffix(".bench.json")


def save_bench_settings(scene_path: str | os.PathLike, settings: dict) -> Path:
    """Write the benchmark settings of a saved scene next to it (``settings_path``)."""
    path = settings_path(scene_path)
    write_atomic(path, json.dumps({"format": _SETTINGS_FORMAT, **settings}, indent=2))
    return path


def compress_npz(path: str | os.PathLike) -> Path:
    """Rewrite an ``.npz`` with the same arrays, deflate-compressed (atomically): a scene's constant
    per-particle columns shrink ~10x, so a 4-avatar scene travels in a third of the space;
    ``numpy.load`` (and ``load_scene``) read it unchanged."""
    from ._io import atomic_open

    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


def cell_ordered(scene):
    """``scene`` with its particles stored in grid order (``sim.cell_order`` within each body), the same simulation."""
    from sim import cell_order

    from .scene import reorder_particles

    return reorder_particles(scene, cell_order(scene.particles.positions, scene.grid, scene.particles.body))


def load_bench_scene(path: str | os.PathLike):
    """``(Scene, settings)`` from a scene ``.npz`` and its ``.bench.json`` (``{}`` if absent)."""
    from .scene import load_scene

    scene = load_scene(path)
    sp = settings_path(path)
    settings = {}
    if sp.is_file():
        settings = json.loads(sp.read_text())
        if settings.get("format") != _SETTINGS_FORMAT:
            raise ValueError(f"{sp}: format must be {_SETTINGS_FORMAT}, got {settings.get('format')}")
    return scene, settings


def scene_paths(spec: str | os.PathLike, counts: list[int]) -> dict[int, Path]:
    """Scene file per avatar count: ``spec`` with ``{n}`` (``bench/table3_n{n}.npz``), a folder
    (``<folder>/scene_n<N>.npz``) or, for one count, a single ``.npz``."""
    spec = str(spec)
    if "{n}" in spec:
        return {n: Path(spec.replace("{n}", str(n))) for n in counts}
    if spec.endswith(".npz"):
        if len(counts) != 1:
            raise ValueError(f"{spec}: one .npz holds one avatar count; give a path with {{n}} or a folder for "
                             f"--avatars {','.join(map(str, counts))}")
        return {counts[0]: Path(spec)}
    return {n: Path(spec) / f"scene_n{n}.npz" for n in counts}


def parse_counts(text: str) -> list[int]:
    """``"1,4"`` -> ``[1, 4]`` (sorted, unique, each >= 1)."""
    try:
        counts = sorted({int(c) for c in str(text).split(",") if c.strip()})
    except ValueError:
        raise ValueError(f"--avatars must be comma-separated integers >= 1, e.g. 1,4, got {text!r}") from None
    if not counts or counts[0] < 1:
        raise ValueError(f"--avatars must be comma-separated integers >= 1, e.g. 1,4, got {text!r}")
    return counts


def bench_settings(cfg, scene, n: int = 1, gap_m: float = 0.0) -> dict:
    """What a run from the saved scene needs of the config: solver options, method, camera."""
    from .config import solver_options

    r = cfg.render
    cam = r.cameras[0] if r.cameras else None
    fov = cam.fov_deg if cam is not None else 40.0
    if cam is not None and cam.type == "static" and cam.eye_m is not None:
        from render import Camera

        target = cam.target_m if cam.target_m is not None else scene.camera_points.mean(0)
        camera = Camera.look_at(cam.eye_m, target, up=cam.up, fov_deg=fov, width=r.width, height=r.height)
    else:  # automatic framing (also stands in for orbit / follow cameras)
        from render import auto_camera

        points = scene.camera_points if len(scene.camera_points) else scene.particles.positions
        camera = auto_camera(points, r.width, r.height, fov, up=cam.up if cam is not None else (0.0, 1.0, 0.0))
    return {"config": cfg.name, "avatars": n, "gap_m": gap_m, "method": cfg.sim.method,
            "solver_options": solver_options(cfg),
            "render": {"width": r.width, "height": r.height, "fov_deg": fov, "background": list(r.background),
                       "camera": _camera_to_dict(camera)}}


def auto_gap(scene, margin_m: float = 0.3) -> float:
    """Distance [m] between copies along x: the scene's x extent (the avatar's swept path and the
    objects, ``scene.camera_points``) plus ``margin_m``, rounded up to 5 cm."""
    pts = scene.camera_points if len(scene.camera_points) else scene.particles.positions
    width = float(pts[:, 0].max() - pts[:, 0].min())
    return round(math.ceil((width + margin_m) / 0.05 - 1e-9) * 0.05, 6)


def copies_config(cfg, n: int, gap_m: float, object_centres: list | None = None):
    """The config with ``n`` copies of its avatars and objects, copy ``k`` shifted by ``k * gap_m``
    along x (``avatars`` list form). Objects placed automatically (``position_m: null``) take
    their centre in the one-copy scene from ``object_centres`` [m] (one (3,) per object)."""
    from .config import config_from_dict, config_to_dict

    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    d = config_to_dict(cfg)
    entries = d.pop("avatars", None) or [{"avatar": d.pop("avatar"), "motion": d.pop("motion")}]
    d.pop("avatar", None)
    d.pop("motion", None)
    avatars, objects = [], []
    for k in range(n):
        for e in entries:
            e = copy.deepcopy(e)
            pos = list(e["avatar"].get("position_m") or (0.0, 0.0, 0.0))
            e["avatar"]["position_m"] = [pos[0] + k * gap_m, pos[1], pos[2]]
            avatars.append(e)
        for i, o in enumerate(d.get("objects") or []):
            o = copy.deepcopy(o)
            centre = o.get("position_m")
            if centre is None:
                if object_centres is None:
                    raise ValueError(f"objects[{i}].position_m is automatic: give its centre in object_centres")
                centre = object_centres[i]
            o["position_m"] = [float(centre[0]) + k * gap_m, float(centre[1]), float(centre[2])]
            if n > 1:
                o["name"] = f"{o.get('name') or o['type']}{k}"
            objects.append(o)
    d["avatars"], d["objects"] = avatars, objects
    d["name"] = f"{cfg.name or 'scene'}_x{n}"
    return config_from_dict(d)


def prepare_copies(cfg, counts: list[int], save: str | os.PathLike | None = None, gap_m: float | None = None) -> dict:
    """Scenes of N side-by-side copies of ``cfg``'s scene (avatars and objects) for each N in ``counts``.

    N = 1 is the config's own scene. Copy ``k`` is shifted by ``k * gap_m`` along x (None =
    ``auto_gap`` of the one-copy scene); automatically placed objects keep the place they take in
    the one-copy scene. Needs the asset libraries (a CPU preparation step).

    Args:
        cfg: The config (``sim.frames`` already the frames the benchmark will run).
        counts: Avatar counts (copies), each >= 1.
        save: Where to write each scene (``scene_paths``: a path with ``{n}`` or a folder) with its
            ``.bench.json``; None = keep them in memory only.
        gap_m: Distance between copies [m].

    Returns:
        ``{n: (Scene, settings)}``.
    """
    from .scene import save_scene
    from .scene_build import prepare_scene

    base = prepare_scene(cfg)
    gap = auto_gap(base) if gap_m is None else float(gap_m)
    centres = [0.5 * (base.particles.positions[o.start: o.start + o.count].min(0)
                      + base.particles.positions[o.start: o.start + o.count].max(0)) for o in base.objects]
    paths = scene_paths(save, counts) if save is not None else {}
    out = {}
    for n in counts:
        scene = base if n == 1 else prepare_scene(copies_config(cfg, n, gap, centres))
        settings = bench_settings(cfg, scene, n, gap)
        if n in paths:
            save_scene(paths[n], scene)
            compress_npz(paths[n])
            save_bench_settings(paths[n], settings)
            log.info("wrote %s (%d avatars, %d particles, grid %s)", paths[n], n, len(scene.particles),
                     scene.grid.shape)
        out[n] = (scene, settings)
    return out
