"""``--dry-run`` reports what a run will cost and writes nothing; a scene whose simulation does not fit the
device's free memory stops before allocating, naming the estimate and the keys that shrink it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import ConfigError, load_config
from pipeline.run import run

REPO = Path(__file__).resolve().parents[2]
SMALL = ["avatar.num_gaussians=1500", "sim.dx_m=0.05", "sim.device=cpu", "sim.frames=6", "eval.frames=[6]"]


def test_dry_run_prints_the_costs_and_writes_nothing(tmp_path):
    out = tmp_path / "never"
    cmd = [sys.executable, str(REPO / "scripts" / "simulate_and_render.py"), "--dry-run", "--out", str(out), "--no-cache",
           *[a for s in SMALL for a in ("--set", s)]]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    text = done.stdout
    for expected in ("particles", "surface Gaussians", "object ball", "nodes at dx 0.05 m", "substeps per frame",
                     "GB on cpu", "ms per substep", "for 6 frames"):
        assert expected in text, text
    assert not out.exists()


def test_a_scene_that_does_not_fit_stops_before_allocating_and_names_the_keys(tmp_path, monkeypatch):
    import pipeline.dry_run as dry

    monkeypatch.setattr(dry, "free_memory_bytes", lambda device: 10_000_000)  # 10 MB free
    with pytest.raises(ConfigError, match=r"needs about 0\.\d\d GB on cpu .* 0\.01 GB are free; to shrink it change "
                                          r"sim\.dx_m"):
        run(load_config(REPO / "configs" / "default.yaml", SMALL + ["render.enabled=false"]), tmp_path, progress=False)
    assert not (tmp_path / "metrics.json").exists()
