#!/usr/bin/env python
"""Render a 3D Gaussian Splatting PLY (INRIA layout) to a PNG.

    python scripts/render_ply.py PLY --out PNG [--width W --height H --fov-deg F]
                                 [--eye x,y,z --target x,y,z --up x,y,z --background r,g,b]
                                 [--antialiased] [--device cpu|cuda:0]

Defaults frame the 2nd-98th percentile box of the means. ``--up`` defaults to a guess: 0,-1,0 for a
trained scene far from the origin (COLMAP / OpenCV y-down, e.g. udon_sh3.ply), else 0,1,0 (this
project's y-up avatars); pass it to choose. See ``render.ply_view``.
"""

import sys

from pipeline.cli import main_render_ply

if __name__ == "__main__":
    sys.exit(main_render_ply())
