# Avatar-to-avatar contact, the paper's high five: two avatars face each other 0.82 m apart and
# raise their hands to meet above the shoulder (procedural `high_five`, mirrored: avatar 0 its right
# hand, avatar 1 its left, so the palms are opposite each other). The commanded motions alone would
# drive the hands into each other; multi-field contact stops them at the palms.
# Claim (tests/pipeline/test_avatar_scenes.py, reduced size: 1500 Gaussians, dx 5 cm, 36 frames): neither hand
# passes through the other: the gap between the two hands' particles, min |x_p - x_q| - (r_p + r_q) with r
# the radius of each particle's rest volume (metrics.json avatars[i].hand_gap_m, pipeline/hand_contact.py),
# stays >= 0 and the hands' centroids never cross (hand_separation_m > 0) at every frame, while for the
# commanded pose the gap goes below -1 cm and the centroids cross (hand_gap_target_m,
# hand_separation_target_m); the contact impulse is equal and opposite within 5 %.
#   python scripts/simulate_and_render.py configs/high_five.yaml --out outputs/high_five
# World frame: metres, seconds, y up, ground at y = 0; avatar 0 faces +z.
avatars:
  - avatar: {type: anny, rig: cmu_mb, num_gaussians: 15000}
    motion: {type: procedural, name: high_five, params: {side: right, duration_s: 1.6, speed: 1.0}}
  - avatar: {type: anny, rig: cmu_mb, num_gaussians: 15000, position_m: [0.0, 0.0, 0.82], yaw_deg: 180.0}
    motion: {type: procedural, name: high_five, params: {side: left, duration_s: 1.6, speed: 1.0}}
objects: []
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 48                  # hands meet at frame 26, part at frame 32, rest by frame 48
  ground_friction: 0.5
  contact: multi_field        # a field per avatar: the hands meet without sticking and separate
  settle_time_s: 0.15
  domain_margin_m: 0.4
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
  # Arms and hands 3x stiffer than the paper's uniform 1e5 Pa body: the palms meet at 2.8 m/s, and at 1e5 Pa
  # (wave speed 10 m/s) they squash into each other at full size (hand gap -4.6 mm; +4.8 mm with these).
  # The paper's uniform body is one switch away: --set 'material.regions={}'.
  regions:
    left_arm: {youngs_modulus_pa: 3.0e5}
    right_arm: {youngs_modulus_pa: 3.0e5}
render:
  width: 512
  height: 512
  cameras:
    - name: side
      eye_m: [3.2, 1.4, 0.38]
      target_m: [0.0, 1.2, 0.38]
      fov_deg: 40.0
eval:
  frames: null
