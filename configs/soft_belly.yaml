# The paper's soft-tissue demo: the avatar jumps, and its belly, soft and only weakly driven
# (kinematic attenuation), lags behind on the way up and wobbles after the landing, while the rest
# of the body follows its pose. World frame: metres, seconds, y up, ground at y = 0; faces +z.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
  phenotype: {weight: 0.85}   # a heavier build, for more belly
motion:
  type: procedural
  name: jump
  params: {duration_s: 2.0, height: 0.3, crouch_depth: 0.15}
objects: []
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 60                  # 2 s at 30 fps
  ground_friction: 0.5
  pose_recovery_alpha: 0.1
  settle_time_s: null         # the two fractions below instead of the pose servo
  pose_tracking_gain: 0.1
  response_damping: 0.2       # the lagging belly's pull on the body decays instead of building up a drift
  domain_margin_m: 0.4
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
  regions:
    belly: {youngs_modulus_pa: 2.0e4, kinematic_attenuation: 0.5}
render:
  width: 512
  height: 512
  cameras:
    - name: side
      eye_m: [2.8, 1.2, 0.5]
      target_m: [0.0, 1.0, 0.1]
      fov_deg: 38.0
eval:
  frames: null
