# The paper's Table-1 protocol: one avatar walking 400 frames at frame_dt 0.02 s, no contact,
# fixed-corotated E = 1e5 Pa, nu = 0.35. Anny's shipped walk cycle, looped (no external data).
#   python scripts/evaluate.py configs/eval_walk.yaml --methods basic,decoupled
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: anny_walk
  params: {speed: 1.0, cycles: 2, end: loop}
objects: []
sim:
  dx_m: 0.025
  frame_dt_s: 0.02
  frames: 401
  substeps: auto
  settle_time_s: null         # the paper's protocol: free response (no pose servo)
  ground: false               # the protocol has no contact: the walk clip's feet slide and dip below y = 0
  domain_margin_m: 0.4
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
render:
  enabled: false
eval:
  frames: [100, 200, 300, 400]
