#!/usr/bin/env python
"""Fit Anny to a trained human Gaussian PLY: template.npz, fit_report.json, fit_preview.png.

    python scripts/fit_template.py AVATAR.ply --out DIR [--pose-hint t|a|star|da|auto] [--up auto|+y|-y|+z]
                                   [--device auto|cpu|cuda]

See ``gaussians.avatars.template_fit`` and the README section "Bring your own trained avatar".
"""

import sys

from pipeline.cli import main_fit_template

if __name__ == "__main__":
    sys.exit(main_fit_template())
