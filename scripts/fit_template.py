#!/usr/bin/env python
"""Fit Anny to a trained human Gaussian PLY: template.npz, fit_report.json, fit_preview.png.

    python scripts/fit_template.py AVATAR.ply --out DIR [--pose-hint t|a|star|da|auto] [--up auto|+y|-y|+z]
                                   [--device auto|cpu|cuda]

See ``gaussians.template_fit`` and the README section "Bring your own trained avatar".
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.cli import main_fit_template  # noqa: E402

if __name__ == "__main__":
    sys.exit(main_fit_template())
