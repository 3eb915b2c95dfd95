# The default avatar walks Anny's shipped walk cycle (no external data), no contact.
avatar:
  type: anny
  rig: cmu_mb
  num_gaussians: 15000
motion:
  type: anny_walk
  params: {speed: 1.0, cycles: 2}
objects: []
sim:
  method: decoupled
  dx_m: 0.025
  frame_dt_s: 0.0333333333
  frames: 90
  substeps: auto
  domain_margin_m: 0.4
render:
  width: 512
  height: 512
  cameras:
    - name: front
      fov_deg: 40.0
    - name: follow             # follow.mp4: tracks the simulated root (pelvis), smoothed
      type: follow
      fov_deg: 40.0
      offset_m: [1.2, 0.5, 3.0]
      smoothing: 0.8
