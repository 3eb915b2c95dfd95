#!/usr/bin/env python
"""Render a 3D Gaussian Splatting PLY (INRIA layout) to a PNG.

    python scripts/render_ply.py PLY --out PNG [--width W --height H --fov-deg F]
                                 [--eye x,y,z --target x,y,z --up x,y,z --background r,g,b]
                                 [--antialiased] [--device cpu|cuda:0]

Defaults frame the 2nd-98th percentile box of the means. ``--up`` defaults to a guess: 0,-1,0 for a
trained scene far from the origin (COLMAP / OpenCV y-down, e.g. udon_sh3.ply), else 0,1,0 (this
project's y-up avatars); pass it to choose. See ``render.ply_view``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from render import render_ply  # noqa: E402


def _triple(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"must be three comma-separated numbers x,y,z, got {text!r}")
    return values


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("ply", type=Path, help="input .ply")
    parser.add_argument("--out", type=Path, required=True, help="output .png (written atomically)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--fov-deg", type=float, default=45.0, help="vertical field of view [deg]")
    parser.add_argument("--eye", type=_triple, default=None, help="camera centre x,y,z (world units)")
    parser.add_argument("--target", type=_triple, default=None, help="look-at point x,y,z")
    parser.add_argument("--up", type=_triple, default=None, help="world up x,y,z (default: guessed)")
    parser.add_argument("--background", type=_triple, default=(1.0, 1.0, 1.0), help="RGB in [0, 1]")
    parser.add_argument("--antialiased", action="store_true", help="gsplat antialiased opacity compensation")
    parser.add_argument("--device", default=None, help="Warp device (default: auto)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        render_ply(args.ply, args.out, width=args.width, height=args.height, fov_deg=args.fov_deg, eye=args.eye,
                   target=args.target, up=args.up, background=args.background, antialiased=args.antialiased,
                   device=args.device)
    except ValueError as e:
        parser.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
