# The Table-1 protocol on a real motion-capture clip: the default avatar walks CMU subject 02,
# trial 01 (../shared/data, see data_manifest.md) at frame_dt 0.02 s, no contact. The clip lasts
# 2.86 s, so the evaluated frames span its 140 frames instead of the synthetic walk's 400.
#   python scripts/evaluate.py configs/eval_walk_cmu.yaml --methods basic,decoupled
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: bvh
  path: ../../shared/data/bvh/02_01_walk.bvh   # relative to this file
  params: {start_frame: 1, end: hold}
objects: []
sim:
  dx_m: 0.025
  frame_dt_s: 0.02
  frames: 141
  substeps: auto
  settle_time_s: null         # the paper's protocol: free response (no pose servo)
  ground: false
  domain_margin_m: 0.4
material:
  youngs_modulus_pa: 1.0e5
  poisson_ratio: 0.35
render:
  enabled: false
eval:
  frames: [35, 70, 105, 140]
