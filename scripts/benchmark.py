#!/usr/bin/env python
"""Time the MPM solver on a scene: a config (prepared here) or a prepared scene .npz.

    python scripts/benchmark.py [CONFIG|SCENE.npz] [--device cpu|cuda] [--method decoupled|basic]
                                [--frames N] [--warmup N] [--save-scene PATH] [--set key=value ...] [--out JSON]

A scene .npz needs only NumPy and Warp (no anny, trimesh, plyfile, yaml): that is how GPU runs go.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.cli import main_benchmark  # noqa: E402

if __name__ == "__main__":
    sys.exit(main_benchmark())
