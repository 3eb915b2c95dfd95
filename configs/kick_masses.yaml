# The paper's kick_masses scene: the default kick, one run per ball mass, same motion. Run it as a sweep:
#   python scripts/sweep.py configs/kick_masses.yaml --grid objects.0.mass_kg=0.5,1.5,8.0 --out outputs/kick_masses
# sweep.csv then holds per mass the ball's exit speed (object_max_speed_mps), the avatar's peak deviation
# from its pose (peak_mean_m) and the standing foot's slip (max_foot_slip_m): a heavier ball leaves slower
# and deflects the leg more (tests/pipeline/test_paper_scenes.py checks it at reduced size).
# The drive is the default scene's (a stiff drive: response_time_s 15 ms, multi-field contact, pose recovery
# 0.8). The ball's stiffness is given as a wave speed (objects[0].wave_speed_mps): each ball is as hard for its
# weight (E = rho c^2: 1e4 Pa at 0.5 kg, 1.6e5 Pa at 8 kg). An 8 kg ball of the light one's 1e4 Pa (set
# objects.0.youngs_modulus_pa instead) is a 16 times denser cushion (wave speed 2.6 m/s): the stiff foot sinks
# into it, the force is bounded by its softness, and it deflects the leg less than 0.5 kg (7.3 vs 7.7 mm at full
# size; bench/NOTES.md, 2026-12-21).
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
    wave_speed_mps: 10.57     # E = rho c^2: 1.0e4 Pa at 0.5 kg, 1.6e5 Pa at 8 kg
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
  contact: multi_field        # a field per body (shared, the paper's sticky grid: the 8 kg ball hangs on the foot)
  pose_recovery_alpha: 0.8    # flesh the ball pressed in back onto the recovered skeleton, 80 % per frame
  settle_time_s: 0.08         # critically damped pose servo (tau, s): the kicking foot is back on its pose before
                              # it lands, even after an 8 kg ball; null = the paper's free response
  response_time_s: 0.015      # the drive's stiffness within a frame (s); null = the paper's drive
  max_bone_deviation_deg: 10.0
  domain_margin_m: 0.8
  domain_upper_m: [null, null, 7.0]   # room along +z for the kicked ball (else the wall 0.8 m on turns it back)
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
