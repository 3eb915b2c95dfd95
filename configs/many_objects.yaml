# The paper's many_objects scene: the avatar walks (Anny's shipped walk cycle, no external data) along +z
# through objects on the ground: a wide low box and a ball in its path, a ball and a box beside it.
# Claim: every object in the path is pushed away (its centre moves >= 5 cm), the ones beside the path stay
# at rest (< 1 cm), and the avatar keeps to its walk (mean distance to its pose bounded). metrics.json:
# objects[i].com_m per frame, avatars[0].mean_m per frame (tests/pipeline/test_object_scenes.py checks it
# at reduced size: the first 1 s, up to the box in the path). Run it:
#   python scripts/simulate_and_render.py configs/many_objects.yaml
# World frame: metres, seconds, y up, ground at y = 0; the avatar starts at the origin facing +z.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: anny_walk
  params: {speed: 1.0, cycles: 2}   # ~0.47 m/s, 3.3 s
objects:
  - {type: box, name: box_in_path, size_m: [0.4, 0.24, 0.14], mass_kg: 2.0, youngs_modulus_pa: 1.0e4,
     position_m: [0.0, 0.12, 0.38], color: [0.9, 0.45, 0.1]}
  - {type: sphere, name: ball_in_path, radius_m: 0.11, mass_kg: 1.0, youngs_modulus_pa: 1.0e4,
     position_m: [0.1, 0.11, 1.05], color: [0.2, 0.6, 0.9]}
  - {type: sphere, name: ball_beside, radius_m: 0.11, mass_kg: 1.0, youngs_modulus_pa: 1.0e4,
     position_m: [0.75, 0.11, 0.5], color: [0.3, 0.8, 0.4]}
  - {type: box, name: box_beside, size_m: [0.2, 0.2, 0.2], mass_kg: 2.0, youngs_modulus_pa: 1.0e4,
     position_m: [-0.75, 0.10, 1.0], color: [0.85, 0.3, 0.6]}
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 100                 # 3.3 s: both walk cycles
  contact: multi_field        # feet and objects separate after a push (the shared grid is sticky)
  domain_margin_m: 0.5
  device: auto
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
render:
  width: 512
  height: 512
  cameras:
    - name: side
      eye_m: [3.2, 1.1, 1.2]
      target_m: [0.0, 0.6, 0.8]
      fov_deg: 45.0
    - name: follow
      type: follow
      fov_deg: 40.0
      offset_m: [1.2, 0.5, 3.0]
eval:
  frames: null
