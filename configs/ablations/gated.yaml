# Ablation, kept for comparison (docs/experiments.md, "The cost"): the best profile
# (version 2) with the steps beyond the dictionary only where the search's winner is in
# doubt (its mean per-camera score below 0.80), on every posture frame but the show's
# first (version 2 carries no arms). Cheaper, most of all on every frame, for a
# few more failure frames on every frame; with posture every 4th frame it lost nothing on
# the held-out suite.
#   vfs estimate ... --config configs/ablations/gated.yaml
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
  clear_score: 0.8
