# Profile "paper": the paper's method with its values, every estimator setting listed at its
# default (estimator/config.py documents each field and what it trades). The fields marked
# "beyond the paper" there are our additions; those that change the method are off here.
#   vfs estimate ... --profile paper
# tests/test_cli.py checks that this file equals the defaults.
profile:
  version: 1
  description: "the paper's method and values: eq. 4-5 silhouettes, nothing beyond the dictionary"
posture_every: 4
initial_heading_deg: null
initial_posture: first
renderer: raster
silhouette:
  threshold: 12.0
  shadow_ratio_min: 0.4
  shadow_ratio_max: 0.9
  shadow_texture_min: 2.0
  shadow_correlation_min: 0.3
  open_px: 2
  close_px: 5
  adapt_rate: 0.01
  adapt_every: 4
  background_frames: 30
  roi_margin_px: 48
  full_frame_every: 10
tracking:
  max_corners: 120
  min_corners: 25
  quality: 0.01
  min_distance_px: 4.0
  window_px: 15
  pyramid_levels: 2
  ransac_px: 1.5
  crop_margin_px: 0
  lost_after: 5
  min_silhouette_px: 1500
  offset_gain: 0.5
search:
  d1_max_deg: 60.0
  n_candidates: 60
  tree_step: 3
  tree_top: 3
  shift_px: 4
  successor_s: 0.3
  max_successors: 30
  matching_scale: 0.5
  similarity: paper  # eq. 4-5; iou: intersection over union (beyond the paper)
  contour_weight: 0.0  # beyond the paper: the outlines' truncated chamfer agreement mixed in
  contour_px: 4
  exhaustive: false
  fused: true
  matching_faces: 0
heading:  # beyond the paper: postures matched at whatever heading she has
  mode: free
  step_deg: 5.0
  steps: 2
  initial_headings: 9
  initial_range_deg: 60.0
  sweep_deg: 60.0
global_pass:  # beyond the paper: the whole dictionary searched coarsely now and then
  every_s: 0.1
  clusters: 96
  cluster_min: 4
  top: 3
  members: 31
  rep_faces: 500
  initial: true
  split: true
  margin: 0.03
beyond:  # beyond the paper: postures between and across the dictionary's (all off here)
  blend_candidates: 0
  blend_fractions: [0.25, 0.5, 0.75]
  arm_donors: 0
  arm_distinct_deg: 0.0
  arm_bases: 1
  arm_spread: 0
  arm_near: 12
  arm_near_spacing_m: 0.03
  refine_steps_deg: []
  refine_joints: [LeftArm, LeftForeArm, RightArm, RightForeArm]
  full_every_s: 0.0
  carry_within_s: 0.015
  clear_score: 1.0
  stop_when_clear: false
smoothing:
  start_d1_deg: 25.0
  window_s: 1.0
  gain: 2.0
  max_rate: 2.5
  lost_d1_deg: 35.0
  lost_s: 0.5
