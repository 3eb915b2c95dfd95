"""Planted feet (pipeline.foot_contact): ankle joints by name, stance phases, slip; measured in a run."""

from __future__ import annotations

import numpy as np

from pipeline.config import load_config
from pipeline.foot_contact import foot_joints, phase_slips, stance_phases
from pipeline.run import run


def test_ankles_are_found_in_every_naming():
    assert foot_joints(["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightFoot"]) == {"left": 3, "right": 5}
    assert foot_joints(["pelvis", "left_ankle", "right_ankle", "left_foot", "right_foot"]) == {"left": 1, "right": 2}
    assert foot_joints(["mixamorig:Hips", "mixamorig:RightFoot", "mixamorig:LeftFoot"]) == {"right": 1, "left": 2}
    assert foot_joints(["root", "spine"]) == {}


def test_stance_phases_of_a_stepping_foot():
    """A foot that stands 10 frames, swings 10 (up and forward 0.5 m), stands 10 again."""
    dt = 1 / 30
    t = np.arange(30)
    swing = np.clip((t - 9) / 11, 0, 1)
    ankle = np.stack([np.zeros(30), 0.08 + 0.1 * np.sin(np.pi * swing), 0.5 * swing], 1)
    # a frame is in stance when the foot is still into and out of it: the swing takes frames 9 and 20
    assert stance_phases(ankle, dt) == [(0, 8), (21, 29)]
    # the simulated ankle drifts 3 mm per frame during the second stance: slip 8 * 3 mm; the first: 0
    sim = ankle.copy()
    sim[21:, 2] += 0.003 * np.arange(9)
    assert np.allclose(phase_slips(sim, ankle, [(0, 8), (21, 29)]), [0.0, 0.024])
    # skating in the target itself is not the simulation's slip
    skate = ankle.copy()
    skate[20:, 0] += 0.002 * np.arange(10)
    assert np.allclose(phase_slips(skate, skate, [(20, 29)]), [0.0])


def test_the_kick_keeps_the_stance_foot_planted_with_the_pose_servo(tmp_path):
    """Reduced default kick with its ball: the standing foot slips <= 1 cm with the servo (default), more
    without it (the paper's free response), and the deviation after the hit decays with the servo."""
    small = ["avatar.num_gaussians=3000", "sim.dx_m=0.04", "sim.device=cpu", "sim.frames=60", "eval.frames=[60]"]
    out = {}
    for name, extra in (("servo", []), ("free", ["sim.settle_time_s=null", "sim.response_time_s=null",
                                                 "sim.pose_recovery_alpha=0"])):
        metrics = run(load_config(overrides=small + extra), tmp_path / name, render=False, progress=False).metrics
        out[name] = metrics["avatars"][0]
    servo, free = out["servo"], out["free"]
    assert servo["feet"]["left"]["stance_phases"] == [[0, 59]]  # the kick stands on the left foot
    assert servo["max_foot_slip_m"] <= 0.01 < free["max_foot_slip_m"], (servo["feet"], free["feet"])
    peak = int(np.argmax(servo["mean_m"]))
    assert servo["mean_m"][-1] < 0.7 * servo["mean_m"][peak] and free["mean_m"][-1] > servo["mean_m"][-1]
