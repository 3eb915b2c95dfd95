#!/usr/bin/env python
"""A contact sheet and an MP4 montage of finished runs (one row / cell per scene).

    python scripts/make_gallery.py RUN_DIR... --out DIR [--frames auto|i,j,k] [--height PX] [--no-montage]
                                   [--configs CONFIG... [--set key.path=value ...] [--run-dir DIR] [--device auto|cpu|cuda]]

Writes DIR/gallery.png and DIR/montage.mp4. ``--configs`` first runs the configs that have no run folder
(RUN_DIR/<config name>, default outputs/) yet.
"""

import sys

from pipeline.cli import main_gallery

if __name__ == "__main__":
    sys.exit(main_gallery())
