# Beyond the paper: the settings with the fewest failure frames measured on the recorded
# four-camera suite (docs/estimation.md, "Beyond the dictionary"): those of
# configs/estimator_arms.yaml (the intersection over union with the outlines' contour
# term, and arm recombination) plus blending: after the search, the winner's posture is
# slerped, every joint and the heading at once, a quarter, half and three quarters of the
# way towards each of the 5 best-scoring other local candidates, and the best-scoring
# blend kept, before the arms are recombined (estimator/blend.py). With the suite's
# rehearsal dictionaries (the default since commit 5a10a81): 1.5% failure frames with
# posture every 4th frame and 1.3% on every frame (docs/estimation.md, "The cross-fades").
# With the dictionaries of the recordings' parts only (`vfs evaluate-suite --vary-parts`):
# 5.5% and 4.8%, against the arms file's 6.8% and 6.0% and the paper's defaults' 14.6%
# and 12.6%.
#
#   vfs estimate ... --config configs/estimator_blend.yaml
#   vfs evaluate-suite --work W --config configs/estimator_blend.yaml
#
# Everything not named here keeps its default (configs/estimator.yaml).
search:
  similarity: iou
  contour_weight: 0.5
  contour_px: 8
  blend_candidates: 5
  blend_fractions: [0.25, 0.5, 0.75]
  arm_donors: 30
