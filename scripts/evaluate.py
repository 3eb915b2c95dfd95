#!/usr/bin/env python
"""Tracking evaluation, one run per method (the paper's Tables 1 and 2).

    python scripts/evaluate.py CONFIG|SCENE.npz [--methods basic,decoupled] [--frames 100,200,300,400]
                               [--out DIR] [--device auto|cpu|cuda] [--save-scene PATH] [--set key=value ...]

Writes DIR/table1.{md,csv,json} and DIR/table2.{md,csv,json}. A scene .npz needs only NumPy and Warp.
"""

import sys

from pipeline.cli import main_evaluate

if __name__ == "__main__":
    sys.exit(main_evaluate())
