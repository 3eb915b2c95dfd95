# The paper's heterogeneous-material scene: the body is Neo-Hookean (E = 1e5 Pa), its garments and hair
# compliant (linear corotated, E = 1e2 - 1e3 Pa) and weakly driven (kinematic_attenuation 0.25, as the
# paper's soft belly: fully driven, every region follows the motion and none deforms, < 0.3 % strain), and
# the avatar jumps: motion alone deforms them. Claim: the compliant regions deform more than the body under
# the same motion, while the pose is kept. metrics.json, per region of the avatar (avatars[0].regions.<name>):
# mean_strain_per_frame (mean over its particles of the largest principal strain max_i |sigma_i - 1|, sigma
# the singular values of the elastic F), max_strain (max over frames of its 99th percentile) and the mean
# distance of its surface Gaussians to their LBS target per frame (tests/pipeline/test_object_scenes.py
# checks it at reduced size). Run it:
#   python scripts/simulate_and_render.py configs/materials.yaml
# World frame: metres, seconds, y up, ground at y = 0; the avatar faces +z.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: procedural
  name: jump
  params: {duration_s: 2.0, height: 0.3, crouch_depth: 0.15}
objects: []
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 60                  # 2 s at 30 fps: crouch, flight (frames ~20-34), landing, standing up
  domain_margin_m: 0.4
  device: auto
material:
  model: neo_hookean
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
  regions:                    # garments from Anny's outfit (surface Gaussians and the filling 1.5 spacings under them)
    shirt: {model: linear_corotated, youngs_modulus_pa: 1.0e3, kinematic_attenuation: 0.25}
    shorts: {model: linear_corotated, youngs_modulus_pa: 1.0e3, kinematic_attenuation: 0.25}
    hair: {model: linear_corotated, youngs_modulus_pa: 1.0e2, kinematic_attenuation: 0.25}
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
