# The paper's soft-belly comparison: configs/soft_belly.yaml's jump (a soft 2e4 Pa belly) with and without
# the belly's kinematic attenuation (the drive of the belly weakened, so it follows by stress). Run it as a
# sweep, one run per attenuation:
#   python scripts/sweep.py configs/soft_belly_jump.yaml --grid material.regions.belly.kinematic_attenuation=0,0.5 --out outputs/soft_belly_jump
# Claim: with attenuation the belly jiggles more after the landing and its jiggle lasts longer. Each run's
# metrics.json has avatars[0].regions.belly.jiggle: amplitude_m (the peak, from the landing on, of the mean
# distance of the belly's surface Gaussians to the LBS under the recovered skeleton, i.e. the tissue's
# motion about the bones, skeleton_distance_m_per_frame) and decay_s (time from that peak until it falls
# below 1/e of it; 0 for a peak under 1 mm, no jiggle) (sweep.csv: belly_jiggle_amplitude_m,
# belly_jiggle_decay_s; tests/pipeline/test_object_scenes.py checks the claim at reduced size).
# World frame: metres, seconds, y up, ground at y = 0; the avatar faces +z.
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
  frames: 60                  # 2 s at 30 fps; the landing is at frame ~35
  ground_friction: 0.5
  pose_recovery_alpha: 0.1
  settle_time_s: null         # the two fractions below instead of the pose servo (as soft_belly.yaml)
  pose_tracking_gain: 0.1
  response_damping: 0.2
  domain_margin_m: 0.4
  skip_idle: false            # both runs simulated: alone, settled and fully driven, the run without
                              # attenuation would otherwise move by LBS, its jiggle 0 by construction
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
  regions:
    belly: {youngs_modulus_pa: 2.0e4, kinematic_attenuation: 0.5}   # the sweep sets the attenuation
render:
  enabled: false              # a sweep measures; render one setting with --set render.enabled=true
  width: 512
  height: 512
  cameras:
    - name: side
      eye_m: [2.8, 1.2, 0.5]
      target_m: [0.0, 1.0, 0.1]
      fov_deg: 38.0
eval:
  frames: null
