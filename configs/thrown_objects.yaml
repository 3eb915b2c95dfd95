# The paper's thrown_objects scene: five objects, Young's modulus 1e3 ... 1e7 Pa, thrown at a standing
# avatar (belly, chest, thighs) at 5 m/s. Claim: stiff ones bounce off as blocks, soft ones squash: an
# object's volumetric strain |det F - 1| falls as its modulus grows, the softest's >= 10x the stiffest's.
# metrics.json, per object: max_volumetric_strain (max over frames of max over its particles),
# max_volumetric_strain_p90 (max over frames of the 90th percentile over its particles: robust to a few
# particles at a contact; what tests/pipeline/test_object_scenes.py checks at reduced size) and both per
# frame; com_m shows the stiff ones coming back. Run it:
#   python scripts/simulate_and_render.py configs/thrown_objects.yaml
# Every object has the same mass (1.5 kg, ~1000 kg/m^3) and speed; the 1e7 Pa one sets the elastic time
# step (wave speed ~115 m/s), so this scene takes ~10x the substeps of the body alone.
# World frame: metres, seconds, y up, ground at y = 0; the avatar faces +z, the objects fly along -z.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: procedural
  name: idle
  params: {duration_s: 2.0}
# Neo-Hookean objects: its log J term keeps the softest from collapsing (fixed corotated lets the 1e3 Pa
# ball flatten to det F ~ 0 and flow through the body). y velocity 0.5 m/s: the ~0.1 s flight drops them
# ~2 cm, so they hit where aimed.
objects:
  - {type: sphere, name: sphere_1e3, radius_m: 0.07, youngs_modulus_pa: 1.0e3, position_m: [0.0, 1.00, 0.50],
     mass_kg: 1.5, model: neo_hookean, poisson_ratio: 0.3, velocity_mps: [0.0, 0.5, -5.0],
     color: [0.95, 0.3, 0.3], num_gaussians: 800}
  - {type: box, name: box_1e4, size_m: [0.12, 0.12, 0.12], youngs_modulus_pa: 1.0e4, position_m: [-0.12, 1.30, 0.50],
     mass_kg: 1.5, model: neo_hookean, poisson_ratio: 0.3, velocity_mps: [0.0, 0.5, -5.0],
     color: [0.95, 0.6, 0.2], num_gaussians: 800}
  - {type: sphere, name: sphere_1e5, radius_m: 0.07, youngs_modulus_pa: 1.0e5, position_m: [0.12, 1.30, 0.50],
     mass_kg: 1.5, model: neo_hookean, poisson_ratio: 0.3, velocity_mps: [0.0, 0.5, -5.0],
     color: [0.9, 0.9, 0.2], num_gaussians: 800}
  - {type: box, name: box_1e6, size_m: [0.12, 0.12, 0.12], youngs_modulus_pa: 1.0e6, position_m: [-0.11, 0.62, 0.50],
     mass_kg: 1.5, model: neo_hookean, poisson_ratio: 0.3, velocity_mps: [0.0, 0.5, -5.0],
     color: [0.3, 0.8, 0.4], num_gaussians: 800}
  - {type: sphere, name: sphere_1e7, radius_m: 0.07, youngs_modulus_pa: 1.0e7, position_m: [0.11, 0.62, 0.50],
     mass_kg: 1.5, model: neo_hookean, poisson_ratio: 0.3, velocity_mps: [0.0, 0.5, -5.0],
     color: [0.3, 0.5, 0.95], num_gaussians: 800}
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 24                  # the flight, the hit (~frame 2), the rebound and the fall
  contact: multi_field        # bodies separate after the hit (the shared grid is sticky: nothing would bounce)
  domain_margin_m: 0.6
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
      eye_m: [2.6, 1.1, 1.4]
      target_m: [0.0, 0.95, 0.2]
      fov_deg: 40.0
eval:
  frames: null
