#!/usr/bin/env python
"""One simulation per config x grid point, on this machine or a Ray cluster.

    python scripts/run_many.py [CONFIG ...] [--grid KEY=V1,V2 ...] [--set key.path=value ...]
                               [--backend local|ray] [--address auto|HOST:PORT] [--gpus-per-run 1]
                               [--out DIR] [--no-render]

Each run goes into DIR/runs/<config>-<hash>/ (complete, or <name>.partial while unfinished); DIR/runs.csv and
runs.json summarise them. Running the same command again skips what finished; see pipeline/batch.py.
"""

import sys

from pipeline.cli import main_run_many

if __name__ == "__main__":
    sys.exit(main_run_many())
