# Trial (docs/experiments.md, "A posture one interval late"): the best profile (version 4)
# with posture_late. A posture frame's fit takes effect posture_every frames later, and
# runs meanwhile beside the position of the frames between (a thread of its own in
# `vfs estimate` and in a live show): no frame set waits for a long posture frame, and
# each carries a posture one interval older.
#   vfs estimate ... --config configs/ablations/posture_late.yaml
posture_late: true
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
