# The paper's kick_masses scene: the default kick, one run per ball mass, same motion. Run it as a sweep:
#   python scripts/sweep.py configs/kick_masses.yaml --grid objects.0.mass_kg=0.5,1.5,8.0 --out outputs/kick_masses
# sweep.csv then holds per mass the ball's exit speed (object_max_speed_mps), the avatar's peak deviation
# from its pose (peak_mean_m) and the standing foot's slip (max_foot_slip_m): a heavier ball leaves slower
# and deflects the leg more (tests/pipeline/test_paper_scenes.py checks it at reduced size).
# The drive is the default scene's before its within-frame stiffness (no sim.response_time_s, a shared grid):
# the leg then yields to the ball, so its deflection is set by the ball's momentum and grows with mass. With
# the default scene's stiff drive (response_time_s 15 ms, multi_field) an 8 kg ball of the same soft material
# (E 1e4 Pa, so a wave speed of 2.6 m/s against 10.5 m/s for 0.5 kg) deflects the leg less than 0.5 kg (7.3 vs
# 7.7 mm at full size): the foot sinks into it and the force is bounded by the ball's stiffness; an 8 kg
# ball of the same wave speed (E 1.6e5 Pa) deflected it more with the 8 ms drive (12.5 mm; bench/NOTES.md,
# 2026-12-21).
# World frame: metres, seconds, y up, ground at y = 0; the avatar faces +z.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
  position_m: [0.0, 0.0, 0.0]
  yaw_deg: 0.0
motion:
  type: procedural
  name: kick
  params: {side: right}
objects:
  - type: sphere
    name: ball
    radius_m: 0.11
    mass_kg: 0.5
    youngs_modulus_pa: 1.0e4
    poisson_ratio: 0.3
    position_m: null          # null: on the ground, in the kicking foot's path
    velocity_mps: [0.0, 0.0, 0.0]
    color: [0.95, 0.55, 0.1]
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 60                  # the kick and 0.7 s after it
  substeps: auto
  gravity_mps2: [0.0, -9.81, 0.0]
  avatar_gravity: false
  ground_friction: 0.5
  contact: shared             # one physics grid (sticky), as the paper; multi_field lets bodies separate
  pose_recovery_alpha: 0.1    # pull particles 10% of the way back onto the recovered skeleton per frame
  settle_time_s: 0.08         # critically damped pose servo (tau, s), stiffer than the sim default 0.15 so the kicking
                              # foot is back on its pose before it lands, even after an 8 kg ball; null = the paper's free response
  max_bone_deviation_deg: 10.0
  domain_margin_m: 0.8
  domain_upper_m: [null, null, 6.0]   # room along +z for the kicked ball (else the wall 0.8 m on turns it back)
  device: auto
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
render:
  enabled: false              # a sweep measures; render one mass with --set render.enabled=true
  width: 512
  height: 512
  cameras:
    - name: front
      fov_deg: 40.0
eval:
  frames: null                # every 10th frame and the last
