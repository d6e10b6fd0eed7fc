# Ablation, kept for comparison (docs/experiments.md, "The cost"): the best profile's
# version 3, the steps beyond the dictionary on every posture frame, also where the
# search's winner already agrees with her silhouettes (`beyond.clear_score: 1`, the
# default). Costlier with posture every 2nd or 4th frame, where every posture frame runs
# the full search; on every frame most frames carry the arms, so it costs about the same.
#   vfs estimate ... --config configs/ablations/ungated.yaml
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
