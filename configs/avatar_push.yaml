# Avatar-to-avatar contact, the paper's push: avatar 0 pushes avatar 1 in the chest with both hands
# (procedural `push`, palms out); avatar 1 stands idle 0.55 m in front of it, facing it. Each avatar has
# its own drive: the pusher's is stiff, a pose servo of 0.05 s (avatar.settle_time_s) and a response time
# of 5 ms (avatar.response_time_s: its hands give way to the other body only for a few ms), so it pushes
# through; the pushed avatar's is compliant (servo 0.3 s, no response time), so it is moved as a whole
# and then settles back onto its pose.
# Claims (tests/pipeline/test_avatar_scenes.py, reduced size: 1500 Gaussians, dx 5 cm, 66 frames): the struck
# avatar's root moves >= 3 cm off its pose (metrics.json avatars[1].root_offset_m; measured 5.9 cm at frame 28)
# and returns to within a third of its peak (1.4 cm at frame 66); the momentum the two avatars exchange
# through multi-field contact (the per-field contact impulse summed in the grid update,
# avatars[i].contact_impulse_Ns / _total_Ns, 27 N s) is equal and opposite within 5 %, over the run and in
# every frame, and points along the push (+z on avatar 1). The peak is about J tau / (e M) (J: the impulse,
# tau: the pushed avatar's settle_time_s, M: its mass): without the pusher's response time J is 17 N s and
# the peak 3.3 cm; a one-tau servo for both (0.15 s) moves it 3 mm.
#   python scripts/simulate_and_render.py configs/avatar_push.yaml --out outputs/avatar_push
# World frame: metres, seconds, y up, ground at y = 0; avatar 0 faces +z.
avatars:
  - avatar: {type: anny, rig: cmu_mb, num_gaussians: 15000, settle_time_s: 0.05,
              response_time_s: 0.005}   # a stiff drive: it pushes through
    motion: {type: procedural, name: push, params: {duration_s: 1.3, speed: 1.5, lean_deg: 30.0}}
  - avatar: {type: anny, rig: cmu_mb, num_gaussians: 15000, position_m: [0.0, 0.0, 0.55], yaw_deg: 180.0,
              settle_time_s: 0.3, response_time_s: null}   # a compliant drive: it gives way, then settles
    motion: {type: procedural, name: idle, params: {duration_s: 1.3}}
objects: []
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 75                  # the push (hands out at frame 21, back at 30) and the settling after it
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
      eye_m: [3.2, 1.2, 0.33]
      target_m: [0.0, 1.0, 0.33]
      fov_deg: 40.0
eval:
  frames: null
