"""Figures of the evaluation and the benchmark, with the optional ``plots`` extra (matplotlib).

* ``plot_table1(result, path)``: Table 1 over the frames, one line per method: mean distance [m] (log
  scale) and PCK@2cm (``scripts/evaluate.py`` writes it as ``table1.png``).
* ``plot_table3(result, path)``: per avatar count, the decoupled substep split into its regions (kinematic
  velocity, kinematic grid, P2G, grid update, G2P) as stacked bars [ms] beside the measured substep
  (``scripts/benchmark.py --avatars`` writes it as ``table3.png``).

``matplotlib_missing(name)`` gives the message to print instead when matplotlib is absent (None when it
is there); every figure is written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path

from gaussians.core.atomic import atomic_open

__all__ = ["TABLE3_REGIONS", "matplotlib_missing", "plot_table1", "plot_table3"]

#: Table 3's per-substep regions stacked in ``plot_table3``: (result key, label).
TABLE3_REGIONS = (("kinematic_velocity_ms_per_substep", "kinematic velocity"),
                  ("kinematic_grid_ms_per_substep", "kinematic grid"), ("p2g_ms", "P2G"),
                  ("grid_update_ms", "grid update"), ("g2p_ms", "G2P"))


def matplotlib_missing(figure: str) -> str | None:
    """None when matplotlib imports (and selects its file-only backend); else why ``figure`` is skipped."""
    try:
        import matplotlib
    except ImportError:
        return f"matplotlib is not installed (pip install -e '.[plots]'): {figure} skipped"
    matplotlib.use("Agg")
    return None


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png")
    plt.close(fig)
    return path


def plot_table1(result: dict, path: str | Path) -> Path:
    """Mean distance [m] (log scale) and PCK@2cm per evaluated frame, a line per method, of an
    ``pipeline.evaluate.evaluate_methods`` result; written to ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    fig, (ax_mean, ax_pck) = plt.subplots(1, 2, figsize=(10.0, 4.0), dpi=120)
    for method, r in result["methods"].items():
        rows = sorted(r["table1"], key=lambda row: row["frame"])
        frames = [row["frame"] for row in rows]
        # a distance of 0 (an untouched, exactly tracked frame) has no place on a log axis
        ax_mean.plot(frames, [row["mean_m"] if row["mean_m"] > 0 else math.nan for row in rows], "-o", ms=3,
                     label=method)
        ax_pck.plot(frames, [row["pck_2cm"] for row in rows], "-o", ms=3, label=method)
    ax_mean.set_yscale("log")
    ax_mean.set_xlabel("frame")
    ax_mean.set_ylabel("mean distance to the LBS target [m]")
    ax_pck.set_xlabel("frame")
    ax_pck.set_ylabel("PCK@2cm")
    ax_pck.set_ylim(-0.02, 1.02)
    for ax in (ax_mean, ax_pck):
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("Table 1: surface Gaussians vs their LBS target", fontsize=10)
    return _save(fig, path)


def plot_table3(result: dict, path: str | Path) -> Path:
    """Per avatar count of a ``pipeline.benchmark.benchmark_table3`` result: the regions of a decoupled
    substep (``TABLE3_REGIONS``, each a median of its own repeats) stacked [ms], with the whole substep as
    measured (a marker: the regions need not add up to it exactly) and the basic one; written to ``path``."""
    import matplotlib.pyplot as plt

    rows = result["rows"]
    labels = [f"{r['avatars']} ({r['particles']:,} particles)" for r in rows]
    positions = range(len(rows))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 * len(rows) + 3.0), 4.5), dpi=120)
    bottom = [0.0] * len(rows)
    for key, name in TABLE3_REGIONS:
        values = [float(r[key]) if r.get(key) is not None and math.isfinite(float(r[key])) else 0.0 for r in rows]
        ax.bar(positions, values, 0.55, bottom=bottom, label=name)
        bottom = [b + v for b, v in zip(bottom, values)]
    for key, marker, name in (("decoupled_ms_per_substep", "D", "decoupled substep (measured)"),
                              ("basic_ms_per_substep", "x", "basic substep (measured)")):
        ax.scatter(positions, [r.get(key, math.nan) for r in rows], marker=marker, color="k", zorder=3, label=name)
    ax.set_xticks(list(positions), labels)
    ax.set_xlabel("avatars")
    ax.set_ylabel("ms per substep")
    ax.set_title(f"Table 3: substep regions ({result.get('device', '')}, {result.get('method', 'decoupled')})",
                 fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)
