"""The paper's scenes as configs, each with its measured claim, at reduced size on the CPU."""

from __future__ import annotations

from pathlib import Path

from pipeline.sweep import parse_grid, run_sweep

REPO = Path(__file__).resolve().parents[2]
SMALL = ["avatar.num_gaussians=2000", "sim.dx_m=0.045", "sim.frames=46", "eval.frames=[46]"]  # contact at ~38


def test_kick_masses_heavier_balls_leave_slower_and_deflect_the_leg_more(tmp_path):
    result = run_sweep(REPO / "configs" / "kick_masses.yaml", parse_grid(["objects.0.mass_kg=0.5,1.5,8.0"]), tmp_path,
                       overrides=SMALL, device="cpu", progress=False)
    rows = sorted(result.rows, key=lambda r: r["objects.0.mass_kg"])
    assert all(r["status"] == "ok" for r in rows), rows
    speeds = [r["object_max_speed_mps"] for r in rows]
    peaks = [r["peak_mean_m"] for r in rows]
    assert speeds[0] > speeds[1] > speeds[2] and speeds[0] > 1.0, speeds
    assert peaks[0] < peaks[1] < peaks[2], peaks
    assert (tmp_path / "sweep.csv").read_text().splitlines()[0].count("object_max_speed_mps") == 1
