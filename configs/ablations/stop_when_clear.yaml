# Ablation, kept for comparison (docs/experiments.md, "The cost: ... where the winner is in
# doubt"): the best profile (version 4) with beyond.stop_when_clear. On the posture frames
# the gate may spare (posture every 2nd or 4th frame), the steps beyond the dictionary end
# as soon as one leaves the fit clear: a winner in doubt that the blending, or a runner-up's
# arm, lifts to clear_score skips the arm searches after it. Cheaper there; on every frame
# it runs as the best profile does. Not the best profile: with posture every 2nd frame it
# found fewer of her arms on the held-out suite.
#   vfs estimate ... --config configs/ablations/stop_when_clear.yaml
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
  clear_score: 0.8
  stop_when_clear: true
