"""``sim.skip_idle`` in whole runs (reduced size, CPU): the same metrics with skipping on and off, and
``metrics.json`` says which bodies each frame simulated."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.config import load_config
from pipeline.run import run

REPO = Path(__file__).resolve().parents[2]
SMALL = ["avatar.num_gaussians=2000", "sim.dx_m=0.045", "sim.device=cpu", "render.enabled=false"]


def _metrics(tmp_path, name: str, *overrides: str) -> dict:
    cfg = load_config(REPO / "configs" / "default.yaml", SMALL + list(overrides))
    return run(cfg, tmp_path / name, progress=False).metrics


def test_a_scene_without_contact_gives_the_same_metrics_with_skipping_on_and_off(tmp_path):
    # The kick without its ball and without the ground: nothing for the avatar to touch.
    common = ["objects=[]", "sim.ground=false", "sim.frames=24", "eval.frames=[8,16,24]"]
    on = _metrics(tmp_path, "on", *common)
    off = _metrics(tmp_path, "off", *common, "sim.skip_idle=false")
    skip = on["skip_idle"]
    assert off["skip_idle"] is None
    assert skip["bodies"] == ["anny"] and skip["frames_simulated"] == {"anny": 0}, skip
    assert skip["frames_without_substeps"] == 24 and skip["particle_frames_simulated"] == 0.0
    assert set(r[0] for r in skip["reasons"]) == {"settled"}
    assert on["timing"]["substeps"] == 0 and off["timing"]["substeps"] > 0
    env = on["environment"]  # what made the run
    assert env["device"] == "CPU" and env["warp"] and env["numpy"] and env["piavatar"], env
    for a, b in zip(on["per_frame"], off["per_frame"]):  # the simulated avatar is 0.02 mm off its pose
        assert a["frame"] == b["frame"]
        assert abs(a["mean_m"] - b["mean_m"]) < 1e-4 and a["pck_1cm"] == b["pck_1cm"] == 1.0, (a, b)
    np.testing.assert_allclose(on["avatars"][0]["root_offset_m"], off["avatars"][0]["root_offset_m"], atol=1e-4)


def test_the_kick_simulates_the_contact_and_skips_the_rest_with_the_same_outcome(tmp_path):
    common = ["sim.frames=46", "eval.frames=[46]"]  # the ball is hit at frame ~37
    on = _metrics(tmp_path, "on", *common)
    off = _metrics(tmp_path, "off", *common, "sim.skip_idle=false")
    skip = on["skip_idle"]
    reasons = [r[0] for r in skip["reasons"]]
    # Near the resting ball at first, alone (skipped) while the leg swings back, simulated for the kick and
    # until its response has settled (measured: frames 35-43), skipped again after.
    assert "settled" in reasons[15:30] and all(r != "settled" for r in reasons[35:42]), reasons
    assert reasons[-1] == "settled", reasons
    assert "asleep" in [r[1] for r in skip["reasons"][15:35]]  # the resting ball sleeps until the foot comes
    assert skip["frames_without_substeps"] > 0 and skip["particle_frames_simulated"] < 0.8, skip
    assert on["timing"]["substeps"] < off["timing"]["substeps"]
    a, b = np.array(on["avatars"][0]["mean_m"]), np.array(off["avatars"][0]["mean_m"])
    assert np.abs(a - b).max() < 5e-4, np.c_[a, b]  # measured: 0.02 mm
    ball_on, ball_off = (np.array(m["objects"][0]["speed_mps"]) for m in (on, off))
    assert abs(ball_on.max() - ball_off.max()) < 0.05 * ball_off.max(), (ball_on.max(), ball_off.max())
