#!/usr/bin/env python
"""Simulate a configured scene with the decoupled (or basic) MPM and render it to MP4 + metrics.

    python scripts/simulate_and_render.py [CONFIG] [--out DIR] [--set key.path=value ...]
                                          [--device auto|cpu|cuda] [--no-render]

CONFIG defaults to configs/default.yaml; DIR to outputs/<config name>/.
"""

import sys

from pipeline.cli import main_simulate

if __name__ == "__main__":
    sys.exit(main_simulate())
