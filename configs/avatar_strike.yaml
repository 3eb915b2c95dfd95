# Avatar-to-avatar contact, the paper's strike: avatar 0 throws a fast straight right punch
# (procedural `punch`) with its weight behind it (the torso leans 15 deg forward as the fist extends) into the
# chest of avatar 1, who stands idle 0.56 m in front of it, facing it, shifted 0.23 m so the resting hands stay
# apart (the fist lands right of its sternum). Each avatar has its own drive: the striker's is stiff (pose servo
# 0.05 s, avatar.settle_time_s, and a 5 ms response time, avatar.response_time_s, so the fist does not give way),
# the struck avatar's compliant (servo 0.3 s): it is knocked back, then settles back onto its pose.
# Claims (tests/pipeline/test_avatar_scenes.py, reduced size: 1500 Gaussians, dx 5 cm, 66 frames): the struck
# avatar's root moves >= 3 cm off its pose (metrics.json avatars[1].root_offset_m; 3.4 cm at frame 24 at this
# size, 3.71 cm at full size) and returns to within a third of its peak (0.33 cm at frame 75 at full size); the
# momentum the two avatars exchange through multi-field contact (the per-field contact impulse summed in the grid
# update, avatars[i].contact_impulse_Ns / _total_Ns; 15.8 N s at full size) is equal and opposite within 5 %, over
# the run and in every frame, and points along the punch (+z on avatar 1). The lean is what reaches 3 cm: the
# servo bounds the root to about J tau / (e M) (tau: the struck avatar's settle_time_s, M: its mass, 60 kg), and
# the lean carries the fist 8 cm deeper while it strikes (J 8.9 -> 15.8 N s, 2.1 -> 3.7 cm), where a nearer target
# would already be touched by the chambered fist; bench/NOTES.md has the variants.
#   python scripts/simulate_and_render.py configs/avatar_strike.yaml --out outputs/avatar_strike
# World frame: metres, seconds, y up, ground at y = 0; avatar 0 faces +z.
avatars:
  - avatar: {type: anny, rig: cmu_mb, num_gaussians: 15000, settle_time_s: 0.05,
              response_time_s: 0.005}   # a stiff drive: the punch goes through
    motion: {type: procedural, name: punch, params: {side: right, duration_s: 1.2, speed: 2.0, lean_deg: 15.0}}
  - avatar: {type: anny, rig: cmu_mb, num_gaussians: 15000, position_m: [-0.23, 0.0, 0.56], yaw_deg: 180.0,
              settle_time_s: 0.3, response_time_s: null}   # a compliant drive: it gives way, then settles
    motion: {type: procedural, name: idle, params: {duration_s: 1.2}}
objects: []
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 75                  # the punch (fist lands at frame 14) and the settling after it
  ground_friction: 0.5
  contact: multi_field        # a field per avatar: they meet without sticking and separate; the impulse is measured
  settle_time_s: 0.15         # critically damped pose servo (tau, s); each avatar above sets its own
  pose_recovery_alpha: 0.1    # flesh back onto the recovered skeleton, 10 % per frame
  bone_pose_recovery_alpha: 1.0  # bone particles back onto their bone's rigid fit every frame
  domain_margin_m: 0.4
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
  density_kgpm3: 1000.0
render:
  width: 512
  height: 512
  cameras:
    - name: side
      eye_m: [3.2, 1.2, 0.28]
      target_m: [0.0, 1.0, 0.28]
      fov_deg: 40.0
eval:
  frames: null
