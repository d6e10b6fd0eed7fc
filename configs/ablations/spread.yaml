# Ablation, kept for comparison (docs/experiments.md, "The take-held-out suite"):
# configs/ablations/blend.yaml plus the dictionary's arms (each arm also tried with 24 arms
# spread over the whole dictionary, then the 12 nearest the best), without the searched
# start of the best profile.
#   vfs estimate ... --config configs/ablations/spread.yaml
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
