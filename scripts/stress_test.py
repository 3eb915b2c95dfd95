#!/usr/bin/env python
"""Numerical stability of a small avatar-ball scene (Young's modulus, Poisson ratio, density, impact
speed, time-step safety factors); each run classified stable / escaped / exploded / nan / error.

    python scripts/stress_test.py [--quick] [--out DIR] [--device auto|cpu|cuda] [--cache-dir DIR [--prepare-only]]

Writes DIR/stress.csv, stress.md and stress_heatmap.png (E x speed). ``--quick`` runs a handful of
cases and exits 1 unless every case inside the documented stable envelope is stable; see
pipeline/stress.py and the README's "Numerical stability" section. ``--cache-dir DIR --prepare-only``
prepares the cases' scenes into DIR; the same command with ``--cache-dir DIR`` elsewhere (a GPU machine
without the body model) then runs them from there.
"""

import sys

from pipeline.cli import main_stress

if __name__ == "__main__":
    sys.exit(main_stress())
