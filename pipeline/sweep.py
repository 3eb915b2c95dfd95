"""Run time against error: one pipeline run (rendering off) per combination of a parameter grid.

``run_sweep(config, grid)`` runs the cartesian product of ``grid`` (config keys -> values) through
``pipeline.run.run`` and records per setting the tracking error at the last evaluated frame (mean
distance [m], RMSE [m], PCK@2cm), how the avatar and the first object responded (peak mean distance [m],
the object's largest speed [m/s], the largest foot slip [m], a belly's jiggle after a landing), the run time (simulation seconds, ms per substep), the substeps and
the particle count; ``write_sweep`` writes ``sweep.csv``, ``sweep.json`` and, when matplotlib is
importable (the ``plots`` extra), ``sweep.png``: run time against mean distance, Pareto front
highlighted. ``pareto_front`` and ``cheapest_within`` work on plain numbers.

Grid keys are dotted config keys (``sim.dx_m``, ``objects.0.mass_kg``) or the short aliases in
``ALIASES`` (``pipeline.grid``); an unknown key is reported by the config loader itself, naming the key.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from ._io import atomic_open, csv_cell, write_atomic
from .backends import BackendOptions, make_executor
from .grid import ALIASES, expand_grid, override_string, parse_grid

__all__ = ["ALIASES", "SweepResult", "parse_grid", "expand_grid", "run_sweep", "pareto_front", "cheapest_within",
           "write_sweep"]

log = logging.getLogger(__name__)

#: The columns of ``sweep.csv`` after the grid keys (units in the names).
RESULT_COLUMNS = ["status", "eval_frame", "mean_m", "rmse_m", "pck_2cm", "peak_mean_m", "object_max_speed_mps",
                  "max_foot_slip_m", "belly_jiggle_amplitude_m", "belly_jiggle_decay_s", "sim_s", "ms_per_substep",
                  "substeps", "particles", "run_dir"]


def pareto_front(costs: Sequence[float], errors: Sequence[float]) -> list[int]:
    """Indices of the points not dominated in (cost, error), both minimised, sorted by cost.

    A point is dominated when another is no worse in both and better in one; points with a
    non-finite cost or error are left out. Equal points are all kept.
    """
    if len(costs) != len(errors):
        raise ValueError(f"costs and errors must have the same length, got {len(costs)} and {len(errors)}")
    pts = [(float(c), float(e), i) for i, (c, e) in enumerate(zip(costs, errors))
           if math.isfinite(float(c)) and math.isfinite(float(e))]
    front = []
    for c, e, i in pts:
        dominated = any(c2 <= c and e2 <= e and (c2 < c or e2 < e) for c2, e2, _ in pts)
        if not dominated:
            front.append((c, e, i))
    return [i for _, _, i in sorted(front)]


def cheapest_within(costs: Sequence[float], errors: Sequence[float], max_error: float) -> int | None:
    """Index of the lowest-cost point with ``error <= max_error`` (ties: the lower error, then the
    first); None when no finite point meets it."""
    if len(costs) != len(errors):
        raise ValueError(f"costs and errors must have the same length, got {len(costs)} and {len(errors)}")
    ok = [(float(c), float(e), i) for i, (c, e) in enumerate(zip(costs, errors))
          if math.isfinite(float(c)) and math.isfinite(float(e)) and float(e) <= max_error]
    return min(ok)[2] if ok else None


@dataclass
class SweepResult:
    """The rows of a sweep (one dict per setting: the grid keys, then ``RESULT_COLUMNS``) and what was
    written. ``pareto``: row indices on the (sim_s, mean_m) Pareto front; ``cheapest``: the row index
    chosen by ``max_error`` (None: none meets it, or no bound given)."""

    config: str
    grid: dict[str, list]
    overrides: list[str]
    rows: list[dict]
    pareto: list[int]
    max_error: float | None = None
    cheapest: int | None = None
    paths: list[Path] = field(default_factory=list)
    plot_skipped: str | None = None


def _load(config, overrides: list[str]):
    from .config import load_config

    return load_config(config, overrides)


def run_sweep(config: str | os.PathLike | None, grid: dict[str, list], out_dir: str | os.PathLike, *,
              overrides: Sequence[str] = (), frames: Sequence[int] | None = None, max_error: float | None = None,
              device: str | None = None, cache_dir: str | os.PathLike | None = None,
              progress: bool = True, backend: BackendOptions | None = None) -> SweepResult:
    """Run every combination of ``grid`` through the pipeline (rendering off) and write the results.

    Args:
        config: YAML config path (None = ``configs/default.yaml``).
        grid: Full config key -> values (``parse_grid``).
        out_dir: Where ``sweep.csv``, ``sweep.json``, ``sweep.png`` and one ``runs/NNN/`` folder per
            setting (its ``metrics.json``, ``config.resolved.yaml``) go.
        overrides: ``--set`` overrides applied to every setting, before the grid's (``sim.skip_idle`` is
            off unless one of them turns it on: a sweep measures the simulation's error and time).
        frames: Evaluated frames (``eval.frames``); the simulation runs to the last of them.
        max_error: Bound on the mean distance [m] at the last evaluated frame for ``cheapest``.
        device: Overrides ``sim.device``.
        cache_dir: Prepared-scene cache (settings that do not change the scene share one preparation,
            made once and shared with the runs that need it, also on a Ray cluster).
        backend: Where the runs go (``pipeline.backends``; default: one after another here). On Ray the
            runs share the cluster's cores, so their times (``sim_s``, the Pareto front's cost) are those
            of concurrent runs; the other columns are the local backend's.

    Every setting's config is loaded and validated before the first run; a bad key or value raises
    ``ConfigError`` (every problem listed once). A setting whose simulation fails (``SimulationError``)
    is recorded with its status and NaN numbers, and the sweep goes on.
    """
    from tqdm import tqdm

    from .config import ConfigError

    out = Path(out_dir)
    base = ["sim.skip_idle=false"] + list(overrides)  # error against time of the simulation itself, every frame
    if frames:
        frames = sorted({int(f) for f in frames})
        base += [f"eval.frames={json.dumps(frames)}", f"sim.frames={frames[-1]}"]
    if device is not None:
        base.append(f"sim.device={device}")
    settings = expand_grid(grid)
    cfgs, problems = [], []
    for setting in settings:
        try:
            cfgs.append(_load(config, base + [override_string(k, v) for k, v in setting.items()]))
        except ConfigError as e:
            lines = str(e).splitlines()
            problems += [ln.strip() for ln in (lines[1:] or lines) if ln.strip() not in problems]
    if problems:
        raise ConfigError(f"sweep of {config or 'configs/default.yaml'}: invalid settings:\n  " + "\n  ".join(problems))
    executor = make_executor(backend or BackendOptions())
    try:
        if executor.name == "local":
            _preload_kernels(cfgs[0].sim.device)
        shared = {}
        if cache_dir is not None:  # each distinct scene prepared once, then shared with its settings' runs
            from .batch import share_scenes
            from .cache import scene_cache_key

            keys = [scene_cache_key(c) for c in cfgs]
            by_key = {}
            for k, setting in zip(keys, settings):
                by_key.setdefault(k, (config, base + [override_string(n, v) for n, v in setting.items()]))
            shared, unprepared = share_scenes(executor, by_key, cache_dir, progress)
            if unprepared:
                raise ConfigError("sweep: preparing a scene failed: " + "; ".join(sorted(set(unprepared.values()))))
        else:
            keys = [None] * len(cfgs)
        rows: list[dict | None] = [None] * len(cfgs)
        bar = tqdm(total=len(cfgs), desc=f"sweep ({executor.name})", unit="run", disable=not progress)

        def finished(i: int, outcome) -> None:
            if outcome.ok:
                rows[i] = {**settings[i], **outcome.value}
            else:  # a dead worker after its retries, or an unexpected error: recorded like a failed simulation
                rows[i] = {**settings[i], **_empty_row(out / "runs" / f"{i:03d}"), "status": f"failed: {outcome.error}"}
                log.warning("sweep setting %d (%s) failed: %s", i, settings[i], outcome.error)
            bar.set_postfix_str(_label(settings[i]))
            bar.update(1)

        executor.map(_sweep_task, [(cfg, str(out / "runs" / f"{i:03d}"), None if cache_dir is None else str(cache_dir),
                                    k, shared.get(k)) for i, (cfg, k) in enumerate(zip(cfgs, keys))], on_done=finished)
        bar.close()
    finally:
        executor.close()
    costs = [r["sim_s"] for r in rows]
    errors = [r["mean_m"] for r in rows]
    result = SweepResult(config=str(config or "configs/default.yaml"), grid=grid, overrides=base, rows=rows,
                         pareto=pareto_front(costs, errors), max_error=max_error,
                         cheapest=None if max_error is None else cheapest_within(costs, errors, max_error))
    write_sweep(result, out)
    return result


def _empty_row(run_dir: Path) -> dict:
    return {"status": "ok", "eval_frame": None, "mean_m": math.nan, "rmse_m": math.nan, "pck_2cm": math.nan,
            "peak_mean_m": math.nan, "object_max_speed_mps": math.nan, "max_foot_slip_m": math.nan,
            "belly_jiggle_amplitude_m": math.nan, "belly_jiggle_decay_s": math.nan, "sim_s": math.nan,
            "ms_per_substep": math.nan, "substeps": None, "particles": None, "run_dir": str(run_dir)}


def _sweep_task(cfg, run_dir: str, cache_dir: str | None, scene_key: str | None, scene_npz: bytes | None) -> dict:
    """One setting's run (rendering off) and its row (``RESULT_COLUMNS``); a stopped simulation is a row with
    its status and NaN numbers. Module level: the Ray backend ships it by reference."""
    from sim import SimulationError

    from .batch import ensure_cached_scene, quiet_worker
    from .run import run

    quiet_worker()
    row = _empty_row(Path(run_dir))
    if cache_dir is not None and scene_key is not None:
        ensure_cached_scene(cache_dir, scene_key, scene_npz)
    try:
        metrics = run(cfg, run_dir, render=False, progress=False, cache_dir=cache_dir).metrics
    except SimulationError as e:
        row["status"] = f"failed: {e}"
        log.warning("sweep run %s failed: %s", run_dir, e)
        return row
    last = metrics["per_frame"][-1] if metrics["per_frame"] else {}
    t = metrics["timing"]
    row.update(eval_frame=last.get("frame"), mean_m=last.get("mean_m", math.nan), rmse_m=last.get("rmse_m", math.nan),
               pck_2cm=last.get("pck_2cm", math.nan), sim_s=t["sim_s"], ms_per_substep=t["ms_per_substep"],
               substeps=t["substeps"], particles=metrics["scene"]["particles"], **_response(metrics))
    return row


def _response(metrics: dict) -> dict:
    """How the first avatar and the first object responded: the avatar's largest mean distance to its
    pose over the run [m], the object's largest speed [m/s] (its exit speed after a kick), the largest
    stance-phase foot slip [m], the belly's jiggle after a landing (amplitude [m], decay time [s];
    ``pipeline.deformation_metrics.jiggle``) (NaN where there is none)."""
    avatar = metrics["avatars"][0] if metrics.get("avatars") else {}
    obj = metrics["objects"][0] if metrics.get("objects") else {}
    slip = avatar.get("max_foot_slip_m")
    jig = avatar.get("regions", {}).get("belly", {}).get("jiggle") or {}
    return {"peak_mean_m": max(avatar.get("mean_m") or [math.nan]),
            "object_max_speed_mps": max(obj.get("speed_mps") or [math.nan]),
            "max_foot_slip_m": math.nan if slip is None else slip,
            "belly_jiggle_amplitude_m": jig.get("amplitude_m", math.nan), "belly_jiggle_decay_s": jig.get("decay_s", math.nan)}


def _preload_kernels(device: str) -> None:
    """Load the solver's Warp modules before the first timed run, so the first setting's simulation time
    does not include it (each run would otherwise be timed fairly except the first)."""
    import warp as wp

    import sim.solver  # noqa: F401  (imports the solver's kernel modules, sim._kernels.*, so Warp knows them)

    from .run import resolve_device

    try:
        wp.load_module("sim", device=resolve_device(device), recursive=True)
    except Exception as e:  # pragma: no cover - a Warp without load_module(name): the first run pays the load
        log.debug("could not preload the solver kernels: %s", e)


def _label(setting: dict) -> str:
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in setting.items()) or "config"


def write_sweep(result: SweepResult, out_dir: str | os.PathLike) -> list[Path]:
    """Write ``sweep.csv`` (atomically), ``sweep.json`` and ``sweep.png`` (if matplotlib is importable;
    else ``result.plot_skipped`` says why); returns the paths written (also in ``result.paths``)."""
    out = Path(out_dir)
    keys = list(result.grid)
    columns = keys + RESULT_COLUMNS
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns + ["pareto"], lineterminator="\n")
    w.writeheader()
    for i, row in enumerate(result.rows):
        w.writerow({**{c: csv_cell(row.get(c)) for c in columns}, "pareto": int(i in result.pareto)})
    paths = [out / "sweep.csv", out / "sweep.json"]
    write_atomic(paths[0], buf.getvalue())
    payload = {"config": result.config, "grid": result.grid, "overrides": result.overrides,
               "cost": "sim_s", "error": "mean_m", "rows": result.rows, "pareto": result.pareto,
               "max_error_m": result.max_error, "cheapest": result.cheapest}
    write_atomic(paths[1], json.dumps(payload, indent=2, default=_json_default, allow_nan=True))
    from .plots import matplotlib_missing

    result.plot_skipped = matplotlib_missing("sweep.png")
    if result.plot_skipped:
        log.info(result.plot_skipped)
    else:
        paths.append(_plot(result, out / "sweep.png"))
    result.paths = paths
    return paths


def _json_default(v):
    return str(v)


def _plot(result: SweepResult, path: Path) -> Path:
    """Run time [s] against mean distance [m], every setting labelled, the Pareto front drawn."""
    import matplotlib.pyplot as plt

    rows = result.rows
    ok = [i for i, r in enumerate(rows) if math.isfinite(r["sim_s"]) and math.isfinite(r["mean_m"])]
    fig, ax = plt.subplots(figsize=(7.5, 5.0), dpi=120)
    ax.scatter([rows[i]["sim_s"] for i in ok], [rows[i]["mean_m"] for i in ok], c="0.6", s=28, label="setting")
    if result.pareto:
        ax.plot([rows[i]["sim_s"] for i in result.pareto], [rows[i]["mean_m"] for i in result.pareto], "-o",
                color="tab:red", ms=6, lw=1.5, label="Pareto front")
    if result.cheapest is not None:
        r = rows[result.cheapest]
        ax.scatter([r["sim_s"]], [r["mean_m"]], s=160, facecolors="none", edgecolors="tab:green", linewidths=2,
                   label=f"cheapest with mean <= {result.max_error:g} m")
    if result.max_error is not None:
        ax.axhline(result.max_error, color="tab:green", ls="--", lw=1)
    for i in ok:
        keys = {k: rows[i][k] for k in result.grid}
        ax.annotate(_label(keys), (rows[i]["sim_s"], rows[i]["mean_m"]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7)
    frame = next((r["eval_frame"] for r in rows if r["eval_frame"] is not None), None)
    times = [rows[i]["sim_s"] for i in ok]
    if times and min(times) > 0 and max(times) / min(times) > 5:
        ax.set_xscale("log")  # run times a grid apart differ by factors
    ax.set_xlabel("simulation time [s]")
    ax.set_ylabel(f"mean distance at frame {frame} [m]" if frame is not None else "mean distance [m]")
    ax.set_title(f"sweep of {Path(result.config).name}: run time vs tracking error", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png")
    plt.close(fig)
    return path
