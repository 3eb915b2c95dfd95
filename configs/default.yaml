# The default scene: the Anny avatar kicks a 0.5 kg ball off the ground plane.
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
    wave_speed_mps: 10.57     # its stiffness as a wave speed: E = rho c^2 = 1.0e4 Pa at 0.5 kg; a heavier ball of this
                              # size is as much stiffer (--set objects.0.mass_kg=8: 1.6e5 Pa), so it is as hard for its
                              # weight; youngs_modulus_pa instead fixes the modulus (an 8 kg ball of 1e4 Pa is a cushion)
    poisson_ratio: 0.3
    position_m: null          # null: on the ground, in the kicking foot's path
    velocity_mps: [0.0, 0.0, 0.0]
    color: [0.95, 0.55, 0.1]
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 75                  # 2.5 s at 30 fps
  substeps: auto
  gravity_mps2: [0.0, -9.81, 0.0]
  avatar_gravity: false
  ground_friction: 0.5
  contact: multi_field        # a field per body: foot and ball meet without sticking and separate (shared: one
                              # sticky grid, as the paper; a heavy ball then hangs on the foot)
  pose_recovery_alpha: 0.8    # pull particles 80% of the way back onto the recovered skeleton per frame, so the
                              # flesh an impact pressed in springs back within a frame or two
  settle_time_s: 0.08         # critically damped pose servo (tau, s), stiffer than the sim default 0.15 so the kicking
                              # foot is back on its pose before it lands, even after an 8 kg ball; null = the paper's free response
  response_time_s: 0.015      # the drive's stiffness within a frame (s): the kicking foot gives way to the ball for
                              # ~15 ms instead of being carried off in the first frame of contact (stiffer: the ball
                              # leaves faster than a foot would send it; 8 ms: 4.9 m/s); null = off (the paper)
  max_bone_deviation_deg: 10.0
  domain_margin_m: 0.8
  domain_upper_m: [null, null, 7.0]   # room along +z for the kicked ball (else the wall 0.8 m on turns it back)
  device: auto
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
render:
  enabled: true
  width: 512
  height: 512
  cameras:
    - name: front
      fov_deg: 40.0
eval:
  frames: null                # every 10th frame and the last
