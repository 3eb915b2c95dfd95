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



def test_after_an_8kg_ball_the_kicking_foot_lands_on_its_pose_and_stays(tmp_path):
    """The kick configs' servo (0.08 s) brings the deflected leg back before the foot lands (frame 62):
    both feet slip <= 1 cm in their stance phases (with 0.15 s the kicking foot landed 1.6 cm off at this size,
    2.8 cm at full size) and the deviation settles."""
    from pipeline.config import load_config
    from pipeline.run import run

    small = ["avatar.num_gaussians=2000", "sim.dx_m=0.045", "sim.frames=70", "eval.frames=[70]", "objects.0.mass_kg=8.0"]
    avatar = run(load_config(REPO / "configs" / "kick_masses.yaml", small), tmp_path, render=False,
                 progress=False).metrics["avatars"][0]
    assert avatar["feet"]["right"]["stance_phases"] == [[62, 69]], avatar["feet"]  # the kicking foot lands
    assert avatar["max_foot_slip_m"] <= 0.01, avatar["feet"]
    assert avatar["mean_m"][-1] < 0.3 * max(avatar["mean_m"]), avatar["mean_m"]

def test_walk_with_the_ground_stays_on_its_pose_with_the_servo(tmp_path):
    """The walk clip's feet dip below the ground, which refuses them; with the pose servo the body returns
    to its pose after every refused step instead of drifting (configs/walk_ground.yaml; full size:
    bench/NOTES.md)."""
    import json

    from pipeline.config import load_config
    from pipeline.run import run

    small = ["avatar.num_gaussians=2000", "sim.dx_m=0.045", "sim.frames=101", "eval.frames=[100]"]
    results = {}
    for name, tau in (("servo", "0.15"), ("free", "null")):
        cfg = load_config(REPO / "configs" / "walk_ground.yaml", small + [f"sim.settle_time_s={tau}"])
        run(cfg, tmp_path / name, render=False, progress=False)
        results[name] = json.loads((tmp_path / name / "metrics.json").read_text())
    servo, free = results["servo"], results["free"]
    at_100 = servo["per_frame"][-1]
    assert at_100["frame"] == 100 and at_100["mean_m"] <= 0.005 and at_100["pck_2cm"] >= 0.95, at_100
    assert servo["avatars"][0]["max_foot_slip_m"] <= 0.01, servo["avatars"][0]["feet"]
    assert free["per_frame"][-1]["mean_m"] > 1.5 * at_100["mean_m"], (free["per_frame"][-1], at_100)


def test_the_default_drive_keeps_the_kicking_leg_nearer_its_pose_and_kicks_harder(tmp_path):
    """``configs/default.yaml``'s within-frame stiffness (``sim.response_time_s`` 15 ms): against the same scene
    without it, the kicking leg's peak distance to its target is smaller and the ball leaves faster (the foot
    gives way for milliseconds instead of the whole frame), and the leg still deflects during the contact."""

    from pipeline.config import load_config
    from pipeline.run import run

    peaks, speeds = {}, {}
    for name, tau in (("stiff", None), ("yielding", "null")):  # the config's own, and none
        cfg = load_config(REPO / "configs" / "default.yaml",
                          SMALL + ["sim.skip_idle=false"] + ([f"sim.response_time_s={tau}"] if tau else []))
        metrics = run(cfg, tmp_path / name, render=False, progress=False).metrics
        leg = metrics["avatars"][0]["regions"]["right_leg"]["mean_distance_m_per_frame"]
        peaks[name], speeds[name] = max(leg), max(metrics["objects"][0]["speed_mps"])
    assert 0.001 < peaks["stiff"] < 0.8 * peaks["yielding"], peaks
    assert speeds["stiff"] > 1.05 * speeds["yielding"] > 1.0, speeds
