# The paper's 400-frame walk (configs/eval_walk.yaml) WITH the ground plane and the default pose servo.
# The walk clip's feet slide and dip below y = 0; the ground refuses that, and without the servo the
# refusal persists as a drift (0.035 m off the pose at frame 400, bench/NOTES.md). With the servo
# (settle_time_s 0.15 s) the body returns to its pose after each refused step. Claim: mean distance at
# frame 400 <= 0.005 m, PCK@2cm >= 0.95, stance-foot slip <= 1 cm (tests/pipeline/test_paper_scenes.py
# checks it at reduced size over the first 2 s). Run it:
#   python scripts/simulate_and_render.py configs/walk_ground.yaml --no-render
# World frame: metres, seconds, y up, ground at y = 0; the avatar faces +z.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: anny_walk
  params: {speed: 1.0, cycles: 2, end: loop}
objects: []
sim:
  dx_m: 0.025
  frame_dt_s: 0.02
  frames: 401
  substeps: auto
  ground: true
  settle_time_s: 0.15         # critically damped pose servo (tau, s)
  domain_margin_m: 0.4
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
render:
  enabled: false
  width: 512
  height: 512
  cameras:
    - name: follow
      type: follow              # keeps its offset from the walking avatar's smoothed root
eval:
  frames: [100, 200, 300, 400]
