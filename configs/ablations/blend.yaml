# Ablation, kept for comparison (docs/experiments.md, "The take-held-out suite"): the best
# profile before the dictionary's arms and the searched start (its version 1):
# configs/ablations/arms.yaml plus blending (the winner slerped towards the 5 best other
# local candidates).
#   vfs estimate ... --config configs/ablations/blend.yaml
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
beyond:
  blend_candidates: 5
  blend_fractions: [0.25, 0.5, 0.75]
  arm_donors: 30
