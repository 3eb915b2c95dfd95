#!/usr/bin/env python
"""Run time against error: one pipeline run (rendering off) per combination of a parameter grid.

    python scripts/sweep.py [CONFIG] --grid dx=0.02,0.015,0.01 --grid substep_safety=0.2,0.4
                            [--set key.path=value ...] [--frames 10,20] [--max-error M] [--out DIR]
                            [--device auto|cpu|cuda] [--no-cache]

Grid keys: dotted config keys (sim.dx_m) or aliases (dx, substep_safety = sim.wave_safety, cfl,
substeps, alpha = sim.pose_recovery_alpha, fill_spacing, method). Writes DIR/sweep.csv, sweep.json
and, with matplotlib (pip install -e ".[plots]"), sweep.png; see pipeline/sweep.py.
"""

import sys

from pipeline.cli import main_sweep

if __name__ == "__main__":
    sys.exit(main_sweep())
