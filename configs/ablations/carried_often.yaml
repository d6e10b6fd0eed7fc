# Ablation, kept for comparison (docs/experiments.md, "The arms carried"):
# configs/ablations/carried.yaml with the arms' full search twice as often (every 0.05 s:
# with posture every 4th frame, every other posture frame). Cheaper than the best profile
# at every 4th frame, dearer than carried.yaml; an arm that moves past its near arms waits
# at most one posture frame.
#   vfs estimate ... --config configs/ablations/carried_often.yaml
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
  full_every_s: 0.05
  carry_within_s: 1.0
