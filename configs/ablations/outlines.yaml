# Ablation, kept for comparison (docs/experiments.md, "The contour term"): the
# intersection over union instead of eq. 5, with the outlines' contour term mixed in, and
# nothing beyond the dictionary. A candidate view costs more than with the paper's measure.
#   vfs estimate ... --config configs/ablations/outlines.yaml
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
