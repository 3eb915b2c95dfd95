"""Numerical stability: a small avatar-ball scene run over material, impact-speed and time-step settings.

The scene (``STRESS_SCENE``): the default config's Anny avatar with 2,000 surface Gaussians on a 5 cm
grid, standing (``idle``), a 0.5 kg ball thrown at its belly with ``speed_mps`` along -z, 6 frames.
Each case varies one or two of the avatar's Young's modulus, Poisson ratio and density, the ball's
speed and the time-step settings (``sim.wave_safety``, ``sim.cfl``, ``sim.substeps``) around
``BASELINE``; ``full_cases`` adds an E x speed grid (the heat map).

Each run is classified (``classify``):

* ``nan``: the solver stopped on a non-finite x, v or F (``SimulationError``);
* ``exploded``: a particle faster than the bound ``3 * speed_mps + 10`` m/s (the run's
  ``sim.max_speed_mps`` is set to it, so the solver stops there), or an object's centre of mass faster
  than it in ``metrics.json``;
* ``escaped``: particle updates were stopped at the domain walls (``scene.escaped_particle_updates``);
* ``error``: another ``SimulationError`` (e.g. more than ``max_substeps`` substeps needed);
* ``stable``: none of these.

``ENVELOPE`` holds the ranges measured to be stable (automatic substeps); ``envelope_failures`` lists
the cases inside it that were not. ``write_stress`` writes ``stress.csv``, ``stress.md`` and
``stress_heatmap.png`` (matplotlib when importable, else NumPy cells through ``render.write_png``).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ._io import atomic_open, write_atomic

__all__ = ["STATUSES", "BASELINE", "ENVELOPE", "STRESS_SCENE", "StressCase", "speed_bound", "classify",
           "case_overrides", "quick_cases", "full_cases", "in_envelope", "case_config", "prepare_stress_scenes",
           "run_case", "run_stress",
           "envelope_failures", "write_stress"]

log = logging.getLogger(__name__)

STATUSES = ("stable", "escaped", "exploded", "nan", "error")

#: ``--set`` overrides of ``configs/default.yaml`` that make the stress scene (the ball, objects[0],
#: starts 0.35 m in front of the avatar's belly; its velocity is set per case). The 1.2 m domain margin
#: keeps a ball that bounces back at ~7 m/s (E = 1e5 Pa, 20 m/s impact) inside the grid for the 6
#: frames: with the default 0.8 m it reached the wall, which is flight, not instability. The domain is
#: box + margin on every axis (the default scene's room for the kicked ball, ``domain_upper_m``, is off).
STRESS_SCENE = [
    "avatar.num_gaussians=2000", "sim.dx_m=0.05", "motion.name=idle", "motion.params={}", "sim.frames=6",
    "eval.frames=[6]", "objects.0.position_m=[0.0,1.1,0.35]", "sim.domain_margin_m=1.2", "sim.domain_upper_m=null",
    "render.enabled=false",
]

#: The case parameters and their config keys (``speed_mps`` sets ``objects.0.velocity_mps = (0, 0, -speed)``).
PARAMETER_KEYS = {
    "youngs_modulus_pa": "material.youngs_modulus_pa",  # the avatar's (bones included)
    "poisson_ratio": "material.poisson_ratio",
    "density_kgpm3": "material.density_kgpm3",
    "speed_mps": "objects.0.velocity_mps",
    "wave_safety": "sim.wave_safety",
    "cfl": "sim.cfl",
    "substeps": "sim.substeps",
}

#: Every case starts from these values (the default scene's material and time-step settings).
BASELINE: dict[str, Any] = {"youngs_modulus_pa": 1.0e5, "poisson_ratio": 0.35, "density_kgpm3": 1000.0,
                            "speed_mps": 5.0, "wave_safety": 0.4, "cfl": 0.5, "substeps": "auto"}

#: The ranges measured stable on the stress scene (closed intervals; ``substeps`` must be ``auto``).
#: See the README's "Numerical stability" section for the runs behind them.
ENVELOPE: dict[str, tuple[float, float]] = {
    "youngs_modulus_pa": (1.0e2, 1.0e7),
    "poisson_ratio": (0.2, 0.49),
    "density_kgpm3": (100.0, 10000.0),
    "speed_mps": (0.0, 20.0),
    "wave_safety": (0.1, 0.7),
    "cfl": (0.25, 0.5),
}


@dataclass(frozen=True)
class StressCase:
    """One run: ``params`` are the values that differ from ``BASELINE`` (see ``PARAMETER_KEYS``)."""

    name: str
    group: str
    params: dict = field(default_factory=dict)

    def values(self) -> dict[str, Any]:
        """All parameters: ``BASELINE`` updated with ``params``."""
        unknown = sorted(set(self.params) - set(BASELINE))
        if unknown:
            raise ValueError(f"stress case {self.name!r}: unknown parameters {unknown}; allowed: {sorted(BASELINE)}")
        return {**BASELINE, **self.params}


def speed_bound(speed_mps: float) -> float:
    """The speed [m/s] beyond which a run counts as exploded: ``3 * speed_mps + 10``."""
    return 3.0 * float(speed_mps) + 10.0


def case_overrides(case: StressCase) -> list[str]:
    """The ``--set`` overrides of the case on top of ``STRESS_SCENE`` (including ``sim.max_speed_mps``,
    the explosion bound, which the solver enforces on every particle in every substep)."""
    v = case.values()
    out = [f"{PARAMETER_KEYS[k]}={json.dumps(v[k])}" for k in ("youngs_modulus_pa", "poisson_ratio",
                                                                  "density_kgpm3", "wave_safety", "cfl", "substeps")]
    out.append(f"objects.0.velocity_mps=[0.0,0.0,{-float(v['speed_mps'])!r}]")
    out.append(f"sim.max_speed_mps={speed_bound(v['speed_mps'])!r}")
    return out


def classify(metrics: dict | None, error: BaseException | str | None, bound_mps: float) -> tuple[str, str]:
    """``(status, detail)`` of one run, status one of ``STATUSES`` (see the module docstring).

    Args:
        metrics: The run's ``metrics.json`` content (None when it raised).
        error: The ``SimulationError`` (or its message) the run raised, else None.
        bound_mps: The explosion speed bound [m/s] (``speed_bound``).
    """
    if error is not None:
        text = str(error)
        if "non-finite" in text:
            return "nan", text
        if "speed above" in text:
            return "exploded", text
        return "error", text
    if metrics is None:
        raise ValueError("classify: give the run's metrics or the error it raised")
    numbers = [v for row in metrics.get("per_frame", []) for k, v in row.items() if k != "frame"]
    speeds = [s for o in metrics.get("objects", []) for s in o.get("speed_mps", [])]
    if not all(math.isfinite(float(v)) for v in numbers + speeds):
        return "nan", "non-finite tracking metrics or object speeds in metrics.json"
    vmax = max(speeds, default=0.0)
    if vmax > bound_mps:
        return "exploded", f"an object's centre of mass reached {vmax:.3g} m/s > bound {bound_mps:.3g} m/s"
    escaped = int(metrics.get("scene", {}).get("escaped_particle_updates", 0))
    if escaped > 0:
        return "escaped", f"{escaped} particle updates stopped at the domain walls"
    return "stable", ""


def in_envelope(values: dict[str, Any], envelope: dict[str, tuple[float, float]] | None = None) -> bool:
    """Whether a case's parameters (``StressCase.values()``) lie inside ``envelope`` (default ``ENVELOPE``)
    with automatic substeps."""
    env = ENVELOPE if envelope is None else envelope
    if values.get("substeps", "auto") != "auto":
        return False
    return all(lo <= float(values[k]) <= hi for k, (lo, hi) in env.items() if k in values)


def _case(group: str, **params) -> StressCase:
    short = {"youngs_modulus_pa": "E", "poisson_ratio": "nu", "density_kgpm3": "rho", "speed_mps": "v",
             "wave_safety": "safety", "cfl": "cfl", "substeps": "substeps"}
    name = "_".join(f"{short[k]}{v:g}" if isinstance(v, float) else f"{short[k]}{v}" for k, v in params.items())
    return StressCase(name or "baseline", group, dict(params))


def quick_cases() -> list[StressCase]:
    """A handful of cases at the corners of ``ENVELOPE`` plus one forced-unstable case outside it."""
    return [
        _case("baseline"),
        _case("E x speed", youngs_modulus_pa=1.0e2, speed_mps=20.0),  # soft and fast (CFL-limited)
        _case("corners", youngs_modulus_pa=1.0e7, speed_mps=20.0, wave_safety=0.7),  # stiff, fast, largest dt
        _case("corners", poisson_ratio=0.49, density_kgpm3=100.0, wave_safety=0.7),  # fastest waves, largest dt
        _case("forced substeps", youngs_modulus_pa=1.0e7, substeps=1),  # outside: dt = 84 dx / c
    ]


GRID_E = (1.0e2, 1.0e3, 1.0e4, 1.0e5, 1.0e6, 1.0e7)
GRID_SPEED = (0.0, 2.0, 5.0, 10.0, 20.0)


def full_cases() -> list[StressCase]:
    """One parameter at a time around ``BASELINE``, a few pairs, forced substeps and the E x speed grid."""
    cases = [_case("baseline")]
    cases += [_case("E x speed", youngs_modulus_pa=E, speed_mps=v) for E in GRID_E for v in GRID_SPEED]
    cases += [_case("poisson_ratio", poisson_ratio=nu) for nu in (0.2, 0.3, 0.4, 0.45, 0.49)]
    cases += [_case("density_kgpm3", density_kgpm3=rho) for rho in (100.0, 300.0, 3000.0, 10000.0)]
    cases += [_case("wave_safety", wave_safety=s) for s in (0.1, 0.2, 0.6, 0.7, 0.8, 0.9, 1.0, 1.5, 2.0, 4.0)]
    # a soft avatar hit fast: the CFL limit (not the wave speed) sets the substeps
    # (above cfl ~0.6 the ball's own wave speed, E = 1e4 Pa at ~90 kg/m^3, sets the substeps instead)
    cases += [_case("cfl", youngs_modulus_pa=1.0e2, speed_mps=20.0, cfl=c) for c in (0.25, 0.5, 1.0)]
    cases += [_case("pairs", youngs_modulus_pa=1.0e7, poisson_ratio=0.49),
              _case("pairs", youngs_modulus_pa=1.0e2, poisson_ratio=0.49, speed_mps=20.0),
              _case("pairs", youngs_modulus_pa=1.0e7, density_kgpm3=100.0),
              _case("pairs", youngs_modulus_pa=1.0e7, wave_safety=0.7),
              _case("pairs", youngs_modulus_pa=1.0e7, wave_safety=1.0),
              _case("pairs", poisson_ratio=0.49, wave_safety=0.7),
              _case("pairs", density_kgpm3=100.0, wave_safety=0.7),
              _case("pairs", youngs_modulus_pa=1.0e2, wave_safety=1.0, speed_mps=20.0)]
    cases += [c for c in quick_cases() if c.group == "corners"]
    cases += [_case("corners", youngs_modulus_pa=1.0e2, poisson_ratio=0.49, density_kgpm3=10000.0, speed_mps=20.0)]
    cases += [_case("forced substeps", youngs_modulus_pa=E, substeps=n) for E in (1.0e5, 1.0e7) for n in (1, 4)]
    seen, out = set(), []
    for c in cases:  # the grid holds the baseline and the 1-D E and speed cases once
        key = json.dumps(c.values(), sort_keys=True)
        if key not in seen:
            seen.add(key)
            out.append(c)
    return out


def case_config(case: StressCase, *, config: str | os.PathLike | None = None, extra_overrides: Sequence[str] = (),
                device: str | None = None):
    """The ``Config`` of one case: ``config`` (default ``configs/default.yaml``) with ``STRESS_SCENE``, the
    case's overrides, ``extra_overrides`` and ``sim.device=device`` (when given) applied in that order."""
    from .config import load_config

    overrides = list(STRESS_SCENE) + case_overrides(case) + list(extra_overrides)
    if device is not None:
        overrides.append(f"sim.device={device}")
    return load_config(config, overrides)


def prepare_stress_scenes(cases: Sequence[StressCase], cache_dir: str | os.PathLike, *,
                          config: str | os.PathLike | None = None, extra_overrides: Sequence[str] = (),
                          progress: bool = True) -> list[Path]:
    """Prepare every case's scene into the scene cache ``cache_dir`` and simulate nothing; returns the
    distinct cache entries (cases that differ only in solver settings share one).

    A later ``run_stress`` with the same ``cache_dir`` then loads the scenes instead of building them, so
    the stress map can run on a machine without the avatar's body model (e.g. a GPU machine).
    """
    from tqdm import tqdm

    from .cache import prepare_scene_cached, scene_cache_key, scene_cache_path

    entries: list[Path] = []
    for case in tqdm(list(cases), desc="prepare", unit="case", disable=not progress):
        cfg = case_config(case, config=config, extra_overrides=extra_overrides)
        path = scene_cache_path(cache_dir, scene_cache_key(cfg))
        if path in entries:
            continue
        if not path.is_file():  # an entry already there is kept, not loaded
            prepare_scene_cached(cfg, cache_dir)
        entries.append(path)
    return entries


def run_case(case: StressCase, run_dir: str | os.PathLike, *, config: str | os.PathLike | None = None,
             extra_overrides: Sequence[str] = (), device: str | None = None,
             cache_dir: str | os.PathLike | None = None) -> dict:
    """Run one case through the pipeline (rendering off) and return its row: the parameters, the
    status and detail (``classify``), substeps, time, the fastest object speed, escaped updates, the
    tracking error at the last frame and the particle count."""
    from sim import SimulationError

    from .run import run

    values = case.values()
    cfg = case_config(case, config=config, extra_overrides=extra_overrides, device=device)
    bound = speed_bound(values["speed_mps"])
    row: dict[str, Any] = {"case": case.name, "group": case.group, **values, "in_envelope": in_envelope(values),
                           "speed_bound_mps": bound, "status": "", "detail": "", "substeps_run": None,
                           "max_substeps_per_frame": None, "sim_s": math.nan, "ms_per_substep": math.nan,
                           "max_object_speed_mps": math.nan, "escaped_updates": None, "mean_m": math.nan,
                           "particles": None, "wall_s": math.nan}
    t0 = time.perf_counter()
    metrics, error = None, None
    try:
        metrics = run(cfg, run_dir, render=False, progress=False, cache_dir=cache_dir).metrics
    except SimulationError as e:
        error = e
    row["wall_s"] = time.perf_counter() - t0
    row["status"], row["detail"] = classify(metrics, error, bound)
    if metrics is not None:
        t = metrics["timing"]
        dt_min = t["dt_s"]["min"]
        row.update(substeps_run=t["substeps"], sim_s=t["sim_s"], ms_per_substep=t["ms_per_substep"],
                   max_substeps_per_frame=round(cfg.sim.frame_dt_s / dt_min) if dt_min > 0 else None,
                   max_object_speed_mps=max((s for o in metrics["objects"] for s in o["speed_mps"]), default=0.0),
                   escaped_updates=metrics["scene"]["escaped_particle_updates"],
                   mean_m=metrics["per_frame"][-1]["mean_m"] if metrics["per_frame"] else math.nan,
                   particles=metrics["scene"]["particles"])
    return row


def run_stress(cases: Sequence[StressCase], out_dir: str | os.PathLike, *, config: str | os.PathLike | None = None,
               extra_overrides: Sequence[str] = (), device: str | None = None,
               cache_dir: str | os.PathLike | None = None, progress: bool = True) -> list[dict]:
    """Run ``cases`` (each into ``out_dir/runs/NN_name/``), write the tables and the heat map, return the rows.

    ``cache_dir``: prepared-scene cache; None uses a temporary one, removed at the end (cases that
    differ only in solver settings then share one preparation).
    """
    from tqdm import tqdm

    out = Path(out_dir)
    tmp_cache = None
    if cache_dir is None:
        tmp_cache = cache_dir = tempfile.mkdtemp(prefix="stress-cache-")
    rows = []
    try:
        bar = tqdm(list(cases), desc="stress", unit="case", disable=not progress)
        for i, case in enumerate(bar):
            bar.set_postfix_str(case.name)
            row = run_case(case, out / "runs" / f"{i:02d}_{case.name}", config=config,
                           extra_overrides=extra_overrides, device=device, cache_dir=cache_dir)
            log.info("stress case %s: %s %s", case.name, row["status"], row["detail"][:200])
            rows.append(row)
        bar.close()
    finally:
        if tmp_cache is not None:
            shutil.rmtree(tmp_cache, ignore_errors=True)
    write_stress(rows, out)
    return rows


def envelope_failures(rows: Sequence[dict]) -> list[dict]:
    """The rows inside ``ENVELOPE`` whose status is not ``stable``."""
    return [r for r in rows if r["in_envelope"] and r["status"] != "stable"]


CSV_COLUMNS = ["case", "group", "youngs_modulus_pa", "poisson_ratio", "density_kgpm3", "speed_mps", "wave_safety",
               "cfl", "substeps", "in_envelope", "status", "speed_bound_mps", "substeps_run", "max_substeps_per_frame",
               "sim_s", "ms_per_substep", "max_object_speed_mps", "escaped_updates", "mean_m", "particles", "wall_s",
               "detail"]


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def write_stress(rows: Sequence[dict], out_dir: str | os.PathLike) -> list[Path]:
    """``stress.csv`` and ``stress.md`` (atomically) and ``stress_heatmap.png``; returns the paths."""
    out = Path(out_dir)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("nan" if isinstance(r.get(k), float) and math.isnan(r[k]) else r.get(k)) for k in CSV_COLUMNS})
    write_atomic(out / "stress.csv", buf.getvalue())
    md_cols = ["case", "youngs_modulus_pa", "poisson_ratio", "density_kgpm3", "speed_mps", "wave_safety", "cfl",
               "substeps", "in_envelope", "status", "max_substeps_per_frame", "sim_s", "max_object_speed_mps",
               "escaped_updates", "mean_m"]
    heads = ["case", "E [Pa]", "nu", "rho [kg/m^3]", "speed [m/s]", "wave_safety", "cfl", "substeps", "in envelope",
             "status", "substeps/frame (max)", "sim [s]", "max ball speed [m/s]", "escaped", "mean dist [m]"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in md_cols) + " |" for r in rows]
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    failures = envelope_failures(rows)
    text = ("# Stress test\n\n" + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + f" of {len(rows)} cases; "
            + (f"{len(failures)} inside the envelope NOT stable: {', '.join(r['case'] for r in failures)}"
               if failures else "every case inside the envelope is stable") + ".\n\n"
            + "\n".join(lines) + "\n\n"
            + "\n".join(f"- {r['case']}: {r['detail']}" for r in rows if r["detail"]) + "\n")
    write_atomic(out / "stress.md", text)
    return [out / "stress.csv", out / "stress.md", write_heatmap(rows, out / "stress_heatmap.png")]


_COLORS = {"stable": (0.30, 0.69, 0.31), "escaped": (0.99, 0.85, 0.21), "exploded": (0.96, 0.49, 0.0),
           "nan": (0.84, 0.15, 0.16), "error": (0.58, 0.40, 0.74), "": (0.88, 0.88, 0.88)}


def heatmap_grid(rows: Sequence[dict]) -> tuple[list[float], list[float], list[list[str]]]:
    """``(E values, speeds, status[i_E][i_speed])`` of the rows whose other parameters are the baseline's
    (missing cells are ``""``)."""
    others = [k for k in BASELINE if k not in ("youngs_modulus_pa", "speed_mps")]
    sel = [r for r in rows if all(r[k] == BASELINE[k] for k in others)]
    Es = sorted({float(r["youngs_modulus_pa"]) for r in sel})
    vs = sorted({float(r["speed_mps"]) for r in sel})
    cells = [["" for _ in vs] for _ in Es]
    for r in sel:
        cells[Es.index(float(r["youngs_modulus_pa"]))][vs.index(float(r["speed_mps"]))] = r["status"]
    return Es, vs, cells


def write_heatmap(rows: Sequence[dict], path: str | os.PathLike) -> Path:
    """The E x speed status map as a PNG: matplotlib (labelled) when importable, else plain coloured
    cells (rows: E ascending downwards, columns: speed ascending to the right) through ``render.write_png``."""
    path = Path(path)
    Es, vs, cells = heatmap_grid(rows)
    try:
        import matplotlib
    except ImportError:
        import numpy as np

        from render.image import write_png

        cell, line = 40, 2
        img = np.full((max(len(Es), 1) * cell, max(len(vs), 1) * cell, 3), 255, np.uint8)
        for i in range(len(Es)):
            for j in range(len(vs)):
                c = (np.asarray(_COLORS[cells[i][j]]) * 255).astype(np.uint8)
                img[i * cell + line:(i + 1) * cell - line, j * cell + line:(j + 1) * cell - line] = c
        return write_png(path, img)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    substeps = {(float(r["youngs_modulus_pa"]), float(r["speed_mps"])): r.get("max_substeps_per_frame") for r in rows
                if all(r[k] == BASELINE[k] for k in BASELINE if k not in ("youngs_modulus_pa", "speed_mps"))}
    fig, ax = plt.subplots(figsize=(1.2 * max(len(vs), 1) + 2.5, 0.6 * max(len(Es), 1) + 1.8), dpi=120)
    for i in range(len(Es)):
        for j in range(len(vs)):
            ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, color=_COLORS[cells[i][j]], ec="white", lw=2))
            n = substeps.get((Es[i], vs[j]))
            ax.text(j, i, cells[i][j] + (f"\n{n} substeps/frame" if n not in (None, "") else ""), ha="center",
                    va="center", fontsize=7)
    ax.set_xlim(-0.5, len(vs) - 0.5)
    ax.set_ylim(-0.5, len(Es) - 0.5)
    ax.set_xticks(range(len(vs)), [f"{v:g}" for v in vs])
    ax.set_yticks(range(len(Es)), [f"{E:.0e}" for E in Es])
    ax.set_xlabel("ball speed [m/s]")
    ax.set_ylabel("avatar Young's modulus [Pa]")
    ax.set_title("stress scene: status per E x impact speed (auto substeps)", fontsize=10)
    ax.legend(handles=[Patch(color=_COLORS[s], label=s) for s in STATUSES], fontsize=7, loc="upper left",
              bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png")
    plt.close(fig)
    return path
