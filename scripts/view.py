#!/usr/bin/env python
"""Play a run's exported frames in the browser (the viewer extra: pip install -e '.[viewer]').

    python scripts/simulate_and_render.py --out outputs/kick --export-ply --export-particles
    python scripts/view.py outputs/kick [--port 8080] [--host 127.0.0.1]

Then open the printed address: a frame slider, play / pause and speed, the Gaussians, the particles by kind,
the run's cameras as frustums and the ground; see pipeline/viewer.py.
"""

import sys

from pipeline.cli import main_view

if __name__ == "__main__":
    sys.exit(main_view())
