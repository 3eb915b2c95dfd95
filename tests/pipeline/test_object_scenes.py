"""The paper's object and material scenes as configs, each with its measured claim, at reduced size on the CPU.

Numbers quoted are from the 2-core CPU at these settings (``SMALL``); thresholds keep a margin of about 1.5x.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.config import load_config
from pipeline.run import run
from pipeline.sweep import parse_grid, run_sweep

REPO = Path(__file__).resolve().parents[2]
SMALL = ["avatar.num_gaussians=2000", "sim.dx_m=0.045", "sim.device=cpu", "render.enabled=false"]


def _run(name: str, frames: int, tmp_path, extra=(), keep_objects: int | None = None) -> dict:
    cfg = load_config(REPO / "configs" / f"{name}.yaml",
                      SMALL + [f"sim.frames={frames}", f"eval.frames=[{frames}]", *extra])
    if keep_objects is not None:
        cfg.objects = cfg.objects[:keep_objects]
    return run(cfg, tmp_path / name, render=False, progress=False).metrics


def test_thrown_objects_soft_ones_squash_and_stiff_ones_bounce_as_blocks(tmp_path):
    # The 1e7 Pa sphere is left out here: its wave speed (115 m/s) would triple the substeps on the CPU.
    m = _run("thrown_objects", 7, tmp_path, keep_objects=4)
    objects = m["objects"]
    assert [o["name"] for o in objects] == ["sphere_1e3", "box_1e4", "sphere_1e5", "box_1e6"]
    strain = [o["max_volumetric_strain_p90"] for o in objects]  # measured 0.99, 0.54, 0.20, 0.047
    assert all(a > b for a, b in zip(strain, strain[1:])), strain
    assert strain[0] >= 10.0 * strain[-1] and strain[0] > 0.6 and strain[-1] < 0.08, strain
    z = np.array(objects[-1]["com_m"])[:, 2]  # thrown along -z: the stiff box comes back (measured 0.18 -> 0.27 m)
    assert z[-1] > z.min() + 0.03, z
    assert all(len(o["volumetric_strain_per_frame"]) == 8 for o in objects)


def test_materials_compliant_regions_deform_more_than_the_body(tmp_path):
    # A shorter jump (1.65 s, take-off at frame ~15) to keep the CPU run short; 26 frames reach the flight.
    m = _run("materials", 26, tmp_path, ["motion.params={duration_s: 1.65, height: 0.3, crouch_depth: 0.15}"])
    regions = m["avatars"][0]["regions"]
    compliant = {n: max(regions[n]["mean_strain_per_frame"]) for n in ("shirt", "shorts", "hair")}
    body = {n: max(regions[n]["mean_strain_per_frame"]) for n in
            ("torso", "head", "left_arm", "right_arm", "left_leg", "right_leg")}
    # Measured: compliant 0.014-0.020; the body 0.004-0.006, the legs (which meet the ground) 0.011.
    assert min(compliant.values()) > 1.15 * max(body.values()), (compliant, body)
    assert min(compliant.values()) > 2.0 * max(v for n, v in body.items() if not n.endswith("leg")), (compliant, body)
    assert regions["shirt"]["max_strain"] > 2.0 * regions["torso"]["max_strain"], regions  # 0.046 vs 0.015
    assert max(m["avatars"][0]["mean_m"]) < 0.03  # measured 0.014: the pose is kept


def test_many_objects_in_the_path_are_pushed_and_the_others_stay_at_rest(tmp_path):
    # The first 30 frames (1 s) reach the box in the path; the ball further on is met later in the full run.
    m = _run("many_objects", 30, tmp_path)
    moved = {o["name"]: float(np.linalg.norm(np.subtract(o["com_m"][-1], o["com_m"][0]))) for o in m["objects"]}
    assert moved["box_in_path"] > 0.05, moved  # measured 0.35 m (the ball further on: 0.02 m so far)
    assert moved["ball_beside"] < 0.01 and moved["box_beside"] < 0.01, moved  # 5.2 and 4.4 mm: settling on the ground
    assert max(m["avatars"][0]["mean_m"]) < 0.03, m["avatars"][0]["mean_m"]  # measured 0.013


def test_soft_belly_jump_jiggles_more_and_longer_with_attenuation(tmp_path):
    # A coarser grid and a shorter jump (landing at frame ~31) for two CPU runs; 40 frames give ~0.3 s after it.
    result = run_sweep(REPO / "configs" / "soft_belly_jump.yaml",
                       parse_grid(["material.regions.belly.kinematic_attenuation=0,0.5"]), tmp_path,
                       overrides=["avatar.num_gaussians=1500", "sim.dx_m=0.06", "sim.frames=40", "eval.frames=[40]",
                                  "motion.params={duration_s: 1.65, height: 0.3, crouch_depth: 0.15}"],
                       device="cpu", progress=False)
    rows = sorted(result.rows, key=lambda r: r["material.regions.belly.kinematic_attenuation"])
    assert all(r["status"] == "ok" for r in rows), rows
    jiggles = [json.loads((Path(r["run_dir"]) / "metrics.json").read_text())["avatars"][0]["regions"]["belly"]["jiggle"]
               for r in rows]
    assert all(j["from_frame"] > 20 for j in jiggles), jiggles  # a landing was found
    amplitude = [r["belly_jiggle_amplitude_m"] for r in rows]  # measured 0.29 and 8.9 mm
    decay = [r["belly_jiggle_decay_s"] for r in rows]  # measured 0 (no jiggle) and >= 0.27 s (still above 1/e at the end)
    assert amplitude[1] > 3.0 * amplitude[0] and amplitude[1] > 0.002, amplitude
    assert decay[1] > decay[0] + 0.1, decay


def test_landing_frame_and_jiggle_on_known_curves():
    from pipeline.deformation_metrics import jiggle, landing_frame

    lowest = np.r_[np.zeros(5), np.full(6, 0.3), np.zeros(9)]  # in the air at frames 5-10
    assert landing_frame(lowest) == 11
    assert landing_frame(np.zeros(20)) is None and landing_frame(np.r_[np.zeros(5), np.full(3, 0.3)]) is None
    t = np.arange(40) / 30.0
    d = np.r_[np.zeros(10), 0.01 * np.exp(-t[:30] / 0.2)]  # peak 1 cm at frame 10, 1/e after 0.2 s (6 frames)
    j = jiggle(d, 1.0 / 30.0, 10)
    assert j["peak_frame"] == 10 and abs(j["amplitude_m"] - 0.01) < 1e-12 and not j["decay_censored"]
    assert abs(j["decay_s"] - 7 / 30.0) < 1e-9  # the first frame strictly below 1/e
    assert jiggle(np.linspace(0, 1, 20), 0.1, 5)["decay_censored"]
    assert jiggle(0.05 * d, 1.0 / 30.0, 10)["decay_s"] == 0.0  # a 0.5 mm peak is under the 1 mm floor: no jiggle
