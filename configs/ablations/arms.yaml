# Ablation, kept for comparison (docs/experiments.md, "Beyond the dictionary"):
# configs/ablations/outlines.yaml plus arm recombination (each arm of the winner tried
# with the same arm of the 30 best-scoring other local candidates), without blending.
#   vfs estimate ... --config configs/ablations/arms.yaml
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
beyond:
  arm_donors: 30
