# The default avatar does three forward jumps of a real CMU motion-capture clip (subject 01, trial 01,
# "forward jumps"), feet leaving the ground by up to 19 cm and landing again, no objects. File frames
# 161-721 of the 120 fps clip (1.3-6.0 s: jumps at 0.6, 2.3 and 3.7 s of this range) are resampled to
# the 30 fps frames. The clip lies in ../shared/data (see data_manifest.md for its source and licence).
# Its finger channels go through the retarget's finger limits (finger_max_deg, finger_max_dps); this
# clip stays within them.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: bvh
  path: ../../shared/data/bvh/01_01_forward_jumps.bvh   # relative to this file
  params: {start_frame: 161, end_frame: 721, end: hold}
objects: []
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 140
  substeps: auto
  domain_margin_m: 0.4
render:
  width: 512
  height: 512
  cameras:
    - name: front
      fov_deg: 45.0
