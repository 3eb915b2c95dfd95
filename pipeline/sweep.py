"""Run time against error: one pipeline run (rendering off) per combination of a parameter grid.

``run_sweep(config, grid)`` runs the cartesian product of ``grid`` (config keys -> values) through
``pipeline.run.run`` and records per setting the tracking error at the last evaluated frame (mean
distance [m], RMSE [m], PCK@2cm), how the avatar and the first object responded (peak mean distance [m],
the object's largest speed [m/s], the largest foot slip [m], a belly's jiggle after a landing), the run time (simulation seconds, ms per substep), the substeps and
the particle count; ``write_sweep`` writes ``sweep.csv``, ``sweep.json`` and, when matplotlib is
importable (the ``plots`` extra), ``sweep.png``: run time against mean distance, Pareto front
highlighted. ``pareto_front`` and ``cheapest_within`` work on plain numbers.

Grid keys are dotted config keys (``sim.dx_m``, ``objects.0.mass_kg``) or the short aliases in
``ALIASES``; an unknown key is reported by the config loader itself, naming the key.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml

from ._io import atomic_open, write_atomic

__all__ = ["ALIASES", "SweepResult", "parse_grid", "expand_grid", "run_sweep", "pareto_front", "cheapest_within",
           "write_sweep"]

log = logging.getLogger(__name__)

#: Short grid keys and the config keys they stand for.
ALIASES = {
    "dx": "sim.dx_m",
    "substep_safety": "sim.wave_safety",
    "wave_safety": "sim.wave_safety",
    "cfl": "sim.cfl",
    "substeps": "sim.substeps",
    "alpha": "sim.pose_recovery_alpha",
    "fill_spacing": "sim.fill_spacing_m",
    "method": "sim.method",
}

#: The columns of ``sweep.csv`` after the grid keys (units in the names).
RESULT_COLUMNS = ["status", "eval_frame", "mean_m", "rmse_m", "pck_2cm", "peak_mean_m", "object_max_speed_mps",
                  "max_foot_slip_m", "belly_jiggle_amplitude_m", "belly_jiggle_decay_s", "sim_s", "ms_per_substep",
                  "substeps", "particles", "run_dir"]


def _split_top_level(text: str) -> list[str]:
    """Split at commas outside brackets and braces (so ``[0,1,0]`` stays one value)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def _parse_value(text: str) -> Any:
    value = yaml.safe_load(text)
    if isinstance(value, str):  # YAML 1.1 reads "1e5" as a string
        try:
            return float(value)
        except ValueError:
            pass
    return value


def parse_grid(specs: Sequence[str]) -> dict[str, list]:
    """``["dx=0.02,0.01", "substep_safety=0.2,0.4"]`` -> ``{"sim.dx_m": [0.02, 0.01], "sim.wave_safety": [0.2, 0.4]}``.

    Each spec is ``KEY=V1,V2,...``: a dotted config key or an alias of ``ALIASES``, values parsed as
    YAML (commas inside ``[...]`` or ``{...}`` do not split). Order is kept: the last key varies fastest
    in ``expand_grid``. Raises ``ValueError`` naming the spec for a missing ``=``, an empty key or
    value, or a key given twice (also through an alias). Whether a key exists is the config's business
    (``run_sweep`` validates every combination before running any).
    """
    grid: dict[str, list] = {}
    spelled: dict[str, str] = {}
    for spec in specs:
        if "=" not in spec:
            raise ValueError(f"--grid {spec!r}: must look like KEY=V1,V2,... (e.g. dx=0.02,0.01)")
        name, raw = (s.strip() for s in spec.split("=", 1))
        if not name:
            raise ValueError(f"--grid {spec!r}: the key is empty")
        key = ALIASES.get(name, name)
        if key in grid:
            raise ValueError(f"--grid {spec!r}: {key} is already swept (as {spelled[key]!r}); give each key once")
        texts = _split_top_level(raw)
        if any(t == "" for t in texts):
            raise ValueError(f"--grid {spec!r}: empty value; expected comma-separated values like {name}=0.02,0.01")
        values = [_parse_value(t) for t in texts]
        if len({json.dumps(v, sort_keys=True, default=str) for v in values}) != len(values):
            raise ValueError(f"--grid {spec!r}: a value is repeated")
        grid[key] = values
        spelled[key] = name
    return grid


def expand_grid(grid: dict[str, list]) -> list[dict[str, Any]]:
    """The cartesian product of ``grid``: one ``{key: value}`` per combination, the last key varying
    fastest; an empty grid gives one empty setting (the config as it is)."""
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def _override(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value)}"  # JSON is YAML: apply_overrides parses it back to the same value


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
              progress: bool = True) -> SweepResult:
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
        cache_dir: Prepared-scene cache (settings that do not change the scene share one preparation).

    Every setting's config is loaded and validated before the first run; a bad key or value raises
    ``ConfigError`` (every problem listed once). A setting whose simulation fails (``SimulationError``)
    is recorded with its status and NaN numbers, and the sweep goes on.
    """
    from tqdm import tqdm

    from sim import SimulationError

    from .config import ConfigError
    from .run import run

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
            cfgs.append(_load(config, base + [_override(k, v) for k, v in setting.items()]))
        except ConfigError as e:
            lines = str(e).splitlines()
            problems += [ln.strip() for ln in (lines[1:] or lines) if ln.strip() not in problems]
    if problems:
        raise ConfigError(f"sweep of {config or 'configs/default.yaml'}: invalid settings:\n  " + "\n  ".join(problems))
    _preload_kernels(cfgs[0].sim.device)

    rows = []
    bar = tqdm(list(zip(settings, cfgs)), desc="sweep", unit="run", disable=not progress)
    for i, (setting, cfg) in enumerate(bar):
        bar.set_postfix_str(", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in setting.items()))
        run_dir = out / "runs" / f"{i:03d}"
        row = {**setting, "status": "ok", "eval_frame": None, "mean_m": math.nan, "rmse_m": math.nan,
               "pck_2cm": math.nan, "peak_mean_m": math.nan, "object_max_speed_mps": math.nan,
               "max_foot_slip_m": math.nan, "belly_jiggle_amplitude_m": math.nan, "belly_jiggle_decay_s": math.nan,
               "sim_s": math.nan, "ms_per_substep": math.nan, "substeps": None,
               "particles": None, "run_dir": str(run_dir)}
        try:
            metrics = run(cfg, run_dir, render=False, progress=False, cache_dir=cache_dir).metrics
        except SimulationError as e:
            row["status"] = f"failed: {e}"
            log.warning("sweep setting %d (%s) failed: %s", i, setting, e)
        else:
            last = metrics["per_frame"][-1] if metrics["per_frame"] else {}
            t = metrics["timing"]
            row.update(eval_frame=last.get("frame"), mean_m=last.get("mean_m", math.nan),
                       rmse_m=last.get("rmse_m", math.nan), pck_2cm=last.get("pck_2cm", math.nan),
                       sim_s=t["sim_s"], ms_per_substep=t["ms_per_substep"], substeps=t["substeps"],
                       particles=metrics["scene"]["particles"], **_response(metrics))
        rows.append(row)
    bar.close()
    costs = [r["sim_s"] for r in rows]
    errors = [r["mean_m"] for r in rows]
    result = SweepResult(config=str(config or "configs/default.yaml"), grid=grid, overrides=base, rows=rows,
                         pareto=pareto_front(costs, errors), max_error=max_error,
                         cheapest=None if max_error is None else cheapest_within(costs, errors, max_error))
    write_sweep(result, out)
    return result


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
        w.writerow({**{c: _csv_value(row.get(c)) for c in columns}, "pareto": int(i in result.pareto)})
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


def _csv_value(v):
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return "" if v is None else v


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
