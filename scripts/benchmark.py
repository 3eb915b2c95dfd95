#!/usr/bin/env python
"""Time the MPM solver on a scene: a config (prepared here) or a prepared scene .npz.

    python scripts/benchmark.py [CONFIG|SCENE.npz] [--device cpu|cuda] [--method decoupled|basic]
                                [--frames N] [--warmup N] [--save-scene PATH] [--set key=value ...] [--out JSON]

Table 3 (one row per avatar count; scenes of N side-by-side copies of the config's scene):

    python scripts/benchmark.py CONFIG --avatars 1,4 --frames 10 --warmup 2 --save-scene 'bench/table3_n{n}.npz'         --prepare-only                                          # here: writes the scenes (+ .bench.json)
    python3 scripts/benchmark.py 'bench/table3_n{n}.npz' --avatars 1,4 --device cuda --frames 10 --warmup 2         [--repeats R] [--method decoupled|basic] [--width W --height H] [--no-render] --out DIR   # DIR/table3.{md,json}

A scene .npz needs only NumPy and Warp (no anny, trimesh, plyfile, yaml): that is how GPU runs go.
"""

import sys

from pipeline.cli import main_benchmark

if __name__ == "__main__":
    sys.exit(main_benchmark())
