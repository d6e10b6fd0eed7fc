# Ablation, kept for comparison (docs/experiments.md, "The arms carried"): the best
# profile (version 2) with arm recombination and the dictionary's arms in full only once
# every 0.1 s; on the posture frames between, each arm starts from the last posture
# frame's arm and only its nearest dictionary arms are tried. Cheaper on every posture
# frame between the full searches; an arm that jumps further than its near arms between
# two posture frames waits up to 0.1 s to be found.
#   vfs estimate ... --config configs/ablations/carried.yaml
initial_posture: search
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
beyond:
  blend_candidates: 5
  blend_fractions: [0.25, 0.5, 0.75]
  arm_donors: 30
  arm_spread: 24
  arm_near: 12
  full_every_s: 0.1
