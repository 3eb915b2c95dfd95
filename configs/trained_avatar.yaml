# A trained Gaussian human (3DGS / Animatable-Gaussians / GauHuman PLY) kicks the 0.5 kg ball.
# No template needed: Anny is fitted to the Gaussians (up axis, unit, facing, shape and the
# canonical pose: T, A, star or da), cached by the PLY's bytes, and the kick plays from that pose.
# Point `path` at your PLY (relative to this file), or run with
#   python scripts/simulate_and_render.py configs/trained_avatar.yaml --set avatar.path=/abs/my_avatar.ply
# The fit's template.npz, fit_report.json and fit_preview.png land in OUT/template_fit/.
avatar:
  type: ply
  path: my_trained_avatar.ply      # <- your trained avatar (INRIA-layout PLY, SH degree 0-3)
  # template: auto                 # the default; or a template .npz / a saved avatar folder with mesh.npz
  # fit_pose_hint: auto            # t | a | star | da: skip the other starts if you know it
  # fit_up: auto                   # +y | -y | +z | ...: the PLY axis that points up, if detection fails
  # ply_transform: null            # a 4x4 PLY -> world map (rows) overrides the frame detection
  fill: gaussians                  # interior from the Gaussians (garments and hair leave the body mesh)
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
    position_m: null               # on the ground, in the kicking foot's path
    color: [0.95, 0.55, 0.1]
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 75
  substeps: auto
  pose_recovery_alpha: 0.1
  settle_time_s: 0.15         # critically damped pose servo (tau, s); null = the paper's free response
  max_bone_deviation_deg: 10.0
  domain_margin_m: 0.8
  domain_upper_m: [null, null, 6.0]
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
render:
  width: 512
  height: 512
  cameras:
    - name: front
      fov_deg: 40.0
