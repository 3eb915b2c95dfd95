# The default avatar walks a real CMU motion-capture clip (subject 02, trial 01), no contact.
# The clip lies in ../shared/data (see data_manifest.md for its source and licence).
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
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 80
  substeps: auto
  domain_margin_m: 0.4
render:
  width: 512
  height: 512
  cameras:
    - name: front
      fov_deg: 45.0
    - name: orbit              # orbit.mp4: circles the scene's centre, framed automatically
      type: orbit
      fov_deg: 45.0
      elevation_deg: 15.0
      azimuth_speed_dps: 30.0
