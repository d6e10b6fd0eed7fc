# Ablation, kept for comparison (docs/experiments.md, "The arms carried"): the best
# profile with its arms carried at any posture interval, not only between consecutive
# posture frames: arm recombination and the dictionary's arms in full only once every
# 0.1 s, and on the posture frames between, each arm starts from the last posture frame's
# arm and only its nearest dictionary arms are tried. Cheaper with posture every 4th frame
# too; an arm that moves past its near arms in the 40 ms between waits up to 0.1 s.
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
  carry_within_s: 1.0
